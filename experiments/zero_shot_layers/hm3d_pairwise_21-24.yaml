# Zero-shot layer ablation, layers [21,24], hm3d pairwise: paper IoU* / AUC 0.45 / 0.30. Run with `validate`.
extends: [../pairwise_hm3d_zero_shot.yaml]
model:
  layers: "21-24"
