# Aggregator ablation (multiview, hm3d), simple: MoE, [e_i, e_j]: paper IoU* / AUC 0.69 / 0.70.
# Generated from experiments/axes.yaml (axis aggregator): edit there, then run experiments/generate.py.
extends: [../../multiview_hm3d.yaml]
model:
  head: "moe"
  pair_features: "simple"
