# Layer-count ablation, MoE range [21,24], multiview, Gibson: paper IoU* / AUC 0.70 / 0.67.
# Generated from experiments/axes.yaml (axis layers): edit there, then run experiments/generate.py.
extends: [../../multiview_gibson.yaml]
model:
  layers: "21-24"
