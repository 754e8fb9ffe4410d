# Table 5 left (layer-count ablation, Gibson), pairwise, hm3d: every row of axis 'layers' as one head bank
# (one frozen backbone pass per batch; metrics val/<head>/..., checkpoints/heads/<head>/best.ckpt,
# bank_summary_*.md in the run folder; docs/architecture.md, model.bank).
# Generated from experiments/axes.yaml (axis layers): edit there, then run experiments/generate.py.
extends: [../pairwise_hm3d.yaml]
model:
  bank:
    "1-24": {layers: "1-24"}
    "14-24": {layers: "14-24"}
    "19-24": {layers: "19-24"}
    "21-24": {layers: "21-24"}
    "24": {layers: "24"}
    "1-12": {layers: "1-12"}
