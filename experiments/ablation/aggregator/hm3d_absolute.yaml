# Aggregator ablation (multiview, hm3d), absolute: MoE, [e_i, e_j, |e_i-e_j|]: paper IoU* / AUC 0.73 / 0.72.
# Generated from experiments/axes.yaml (axis aggregator): edit there, then run experiments/generate.py.
extends: [../../multiview_hm3d.yaml]
model:
  head: "moe"
  pair_features: "absolute"
