# Layer-count ablation, MoE range [1,24], pairwise, Gibson: paper IoU* / AUC 0.84 / 0.78.
# Generated from experiments/axes.yaml (axis layers): edit there, then run experiments/generate.py.
extends: [../../pairwise_gibson.yaml]
model:
  layers: "1-24"
