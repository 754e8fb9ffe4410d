# Aggregator ablation (multiview, hm3d), standard: full feature, no MoE (layer logits averaged): paper IoU* / AUC 0.72 / 0.70.
# Generated from experiments/axes.yaml (axis aggregator): edit there, then run experiments/generate.py.
extends: [../../multiview_hm3d.yaml]
model:
  head: "standard"
  pair_features: "full"
