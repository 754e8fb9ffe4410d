# Layer-count ablation, MoE range [24], pairwise, Gibson: paper IoU* / AUC 0.82 / 0.74.
# Generated from experiments/axes.yaml (axis layers): edit there, then run experiments/generate.py.
extends: [../../pairwise_gibson.yaml]
model:
  layers: "24"
