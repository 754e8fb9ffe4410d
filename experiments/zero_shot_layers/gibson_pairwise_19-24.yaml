# Zero-shot layer ablation, layers [19,24], gibson pairwise: paper IoU* / AUC 0.52 / 0.36. Run with `validate`.
extends: [../pairwise_gibson_zero_shot.yaml]
model:
  layers: "19-24"
