# Zero-shot layer ablation, layers [19,24], hm3d multiview: paper IoU* / AUC 0.37 / 0.30.
# Run with `validate` (nothing to train).
# Generated from experiments/axes.yaml (axis zero_shot_layers): edit there, then run experiments/generate.py.
extends: [../multiview_hm3d_zero_shot.yaml]
model:
  layers: "19-24"
