# Zero-shot layer ablation, layers [24], hm3d multiview: paper IoU* / AUC 0.34 / 0.29. Run with `validate`.
extends: [../multiview_hm3d_zero_shot.yaml]
model:
  layers: "24"
