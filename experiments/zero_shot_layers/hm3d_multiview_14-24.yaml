# Zero-shot layer ablation, layers [14,24], hm3d multiview: paper IoU* / AUC 0.36 / 0.30. Run with `validate`.
extends: [../multiview_hm3d_zero_shot.yaml]
model:
  layers: "14-24"
