# Supplement, multiview Gibson: Co-VGGT + strength regression branch: paper IoU* / AUC 0.74 / 0.72.
# MSE on the sigmoid strength (target: rel_mat clipped to [0, 1], docs/metrics.md), weighted with BCE.
# Generated from experiments/axes.yaml (axis regression): edit there, then run experiments/generate.py.
extends: [../multiview_gibson.yaml]
model:
  regression_weight: 1.0
