# Zero-shot layer ablation, layers [14,24], hm3d pairwise: paper IoU* / AUC 0.46 / 0.31. Run with `validate`.
extends: [../pairwise_hm3d_zero_shot.yaml]
model:
  layers: "14-24"
