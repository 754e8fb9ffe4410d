# Layer-count ablation, MoE range [1,24], multiview, Gibson: paper IoU* / AUC 0.74 / 0.73.
# Generated from experiments/axes.yaml (axis layers): edit there, then run experiments/generate.py.
extends: [../../multiview_gibson.yaml]
model:
  layers: "1-24"
