# Zero-shot layer ablation, layers [21,24], gibson pairwise: paper IoU* / AUC 0.49 / 0.34. Run with `validate`.
extends: [../pairwise_gibson_zero_shot.yaml]
model:
  layers: "21-24"
