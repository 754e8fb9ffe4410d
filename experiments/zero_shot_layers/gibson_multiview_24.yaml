# Zero-shot layer ablation, layers [24], gibson multiview: paper IoU* / AUC 0.34 / 0.30.
# Run with `validate` (nothing to train).
# Generated from experiments/axes.yaml (axis zero_shot_layers): edit there, then run experiments/generate.py.
extends: [../multiview_gibson_zero_shot.yaml]
model:
  layers: "24"
