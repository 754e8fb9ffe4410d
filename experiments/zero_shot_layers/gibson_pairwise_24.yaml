# Zero-shot layer ablation, layers [24], gibson pairwise: paper IoU* / AUC 0.41 / 0.29. Run with `validate`.
extends: [../pairwise_gibson_zero_shot.yaml]
model:
  layers: "24"
