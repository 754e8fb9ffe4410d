# Table 4 (aggregator ablation, multiview), gibson: every row of axis 'aggregator' as one head bank
# (one frozen backbone pass per batch; metrics val/<head>/..., checkpoints/heads/<head>/best.ckpt,
# bank_summary_*.md in the run folder; docs/architecture.md, model.bank).
# Generated from experiments/axes.yaml (axis aggregator): edit there, then run experiments/generate.py.
extends: [../multiview_gibson.yaml]
model:
  bank:
    "simple": {head: "moe", pair_features: "simple"}
    "product": {head: "moe", pair_features: "product"}
    "absolute": {head: "moe", pair_features: "absolute"}
    "standard": {head: "standard", pair_features: "full"}
    "full": {head: "moe", pair_features: "full"}
