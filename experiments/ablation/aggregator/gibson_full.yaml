# Aggregator ablation (multiview, gibson), full: Co-VGGT: MoE, [e_i, e_j, |e_i-e_j|, e_i*e_j]: paper IoU* / AUC 0.74 / 0.73.
# Generated from experiments/axes.yaml (axis aggregator): edit there, then run experiments/generate.py.
extends: [../../multiview_gibson.yaml]
model:
  head: "moe"
  pair_features: "full"
