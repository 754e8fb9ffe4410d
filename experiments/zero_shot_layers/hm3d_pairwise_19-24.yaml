# Zero-shot layer ablation, layers [19,24], hm3d pairwise: paper IoU* / AUC 0.47 / 0.33. Run with `validate`.
extends: [../pairwise_hm3d_zero_shot.yaml]
model:
  layers: "19-24"
