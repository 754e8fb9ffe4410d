# Aggregator ablation (multiview, gibson), absolute: MoE, [e_i, e_j, |e_i-e_j|]: paper IoU* / AUC 0.74 / 0.71.
# Generated from experiments/axes.yaml (axis aggregator): edit there, then run experiments/generate.py.
extends: [../../multiview_gibson.yaml]
model:
  head: "moe"
  pair_features: "absolute"
