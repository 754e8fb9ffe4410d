# Layer-count ablation, MoE range [24], multiview, Gibson: paper IoU* / AUC 0.69 / 0.66.
# Generated from experiments/axes.yaml (axis layers): edit there, then run experiments/generate.py.
extends: [../../multiview_gibson.yaml]
model:
  layers: "24"
