# Table 6 and supplement Table S1 (zero-shot layer ablation), hm3d, multiview: every row of axis 'zero_shot_layers' as one head bank
# (one frozen backbone pass per batch; metrics val/<head>/..., checkpoints/heads/<head>/best.ckpt,
# bank_summary_*.md in the run folder; docs/architecture.md, model.bank).
# Generated from experiments/axes.yaml (axis zero_shot_layers): edit there, then run experiments/generate.py.
extends: [../multiview_hm3d_zero_shot.yaml]
model:
  bank:
    "1-24": {layers: "1-24"}
    "4-24": {layers: "4-24"}
    "9-24": {layers: "9-24"}
    "14-24": {layers: "14-24"}
    "16-24": {layers: "16-24"}
    "19-24": {layers: "19-24"}
    "21-24": {layers: "21-24"}
    "24": {layers: "24"}
