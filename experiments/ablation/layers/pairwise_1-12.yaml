# Layer-count ablation, MoE range [1,12], pairwise, Gibson: paper IoU* / AUC 0.30 / 0.11.
# Generated from experiments/axes.yaml (axis layers): edit there, then run experiments/generate.py.
extends: [../../pairwise_gibson.yaml]
model:
  layers: "1-12"
