# Zero-shot layer ablation, layers [4,24], gibson pairwise: paper IoU* / AUC 0.50 / 0.32. Run with `validate`.
extends: [../pairwise_gibson_zero_shot.yaml]
model:
  layers: "4-24"
