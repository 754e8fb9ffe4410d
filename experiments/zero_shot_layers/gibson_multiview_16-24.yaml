# Zero-shot layer ablation, layers [16,24], gibson multiview: paper IoU* / AUC 0.36 / 0.31. Run with `validate`.
extends: [../multiview_gibson_zero_shot.yaml]
model:
  layers: "16-24"
