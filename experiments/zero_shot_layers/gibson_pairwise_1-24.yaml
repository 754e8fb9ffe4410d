# Zero-shot layer ablation, layers [1,24], gibson pairwise: paper IoU* / AUC 0.50 / 0.31. Run with `validate`.
extends: [../pairwise_gibson_zero_shot.yaml]
model:
  layers: "1-24"
