# Aggregator ablation (multiview, gibson), simple: MoE, [e_i, e_j]: paper IoU* / AUC 0.67 / 0.70.
# Generated from experiments/axes.yaml (axis aggregator): edit there, then run experiments/generate.py.
extends: [../../multiview_gibson.yaml]
model:
  head: "moe"
  pair_features: "simple"
