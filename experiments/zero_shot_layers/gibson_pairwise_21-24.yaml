# Zero-shot layer ablation, layers [21,24], gibson pairwise: paper IoU* / AUC 0.49 / 0.34.
# Run with `validate` (nothing to train).
# Generated from experiments/axes.yaml (axis zero_shot_layers): edit there, then run experiments/generate.py.
extends: [../pairwise_gibson_zero_shot.yaml]
model:
  layers: "21-24"
