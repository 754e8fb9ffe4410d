# Layer-count ablation, MoE range [1,12], multiview, Gibson: paper IoU* / AUC 0.53 / 0.50.
# Generated from experiments/axes.yaml (axis layers): edit there, then run experiments/generate.py.
extends: [../../multiview_gibson.yaml]
model:
  layers: "1-12"
