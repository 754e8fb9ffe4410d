# Layer-count ablation, MoE range [19,24], pairwise, Gibson: paper IoU* / AUC 0.83 / 0.75.
# Generated from experiments/axes.yaml (axis layers): edit there, then run experiments/generate.py.
extends: [../../pairwise_gibson.yaml]
model:
  layers: "19-24"
