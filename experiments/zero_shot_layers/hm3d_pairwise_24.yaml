# Zero-shot layer ablation, layers [24], hm3d pairwise: paper IoU* / AUC 0.37 / 0.27. Run with `validate`.
extends: [../pairwise_hm3d_zero_shot.yaml]
model:
  layers: "24"
