# Aggregator ablation (multiview, gibson), standard: full feature, no MoE (layer logits averaged): paper IoU* / AUC 0.69 / 0.68.
# Generated from experiments/axes.yaml (axis aggregator): edit there, then run experiments/generate.py.
extends: [../../multiview_gibson.yaml]
model:
  head: "standard"
  pair_features: "full"
