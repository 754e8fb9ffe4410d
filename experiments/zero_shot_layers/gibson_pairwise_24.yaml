# Zero-shot layer ablation, layers [24], gibson pairwise: paper IoU* / AUC 0.41 / 0.29.
# Run with `validate` (nothing to train).
# Generated from experiments/axes.yaml (axis zero_shot_layers): edit there, then run experiments/generate.py.
extends: [../pairwise_gibson_zero_shot.yaml]
model:
  layers: "24"
