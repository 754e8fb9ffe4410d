# Zero-shot layer ablation, layers [4,24], gibson multiview: paper IoU* / AUC 0.37 / 0.30. Run with `validate`.
extends: [../multiview_gibson_zero_shot.yaml]
model:
  layers: "4-24"
