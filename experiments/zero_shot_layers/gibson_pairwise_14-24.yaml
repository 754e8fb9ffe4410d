# Zero-shot layer ablation, layers [14,24], gibson pairwise: paper IoU* / AUC 0.51 / 0.33. Run with `validate`.
extends: [../pairwise_gibson_zero_shot.yaml]
model:
  layers: "14-24"
