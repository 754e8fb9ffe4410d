# Zero-shot layer ablation, layers [1,24], hm3d pairwise: paper IoU* / AUC 0.46 / 0.31.
# Run with `validate` (nothing to train).
# Generated from experiments/axes.yaml (axis zero_shot_layers): edit there, then run experiments/generate.py.
extends: [../pairwise_hm3d_zero_shot.yaml]
model:
  layers: "1-24"
