# Layer-count ablation, MoE range [14,24], pairwise, Gibson: paper IoU* / AUC 0.84 / 0.77.
# Generated from experiments/axes.yaml (axis layers): edit there, then run experiments/generate.py.
extends: [../../pairwise_gibson.yaml]
model:
  layers: "14-24"
