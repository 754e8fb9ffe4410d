# Supplement Table S5 (strength regression branch, Gibson), multiview: every row of axis 'regression' as one head bank
# (one frozen backbone pass per batch; metrics val/<head>/..., checkpoints/heads/<head>/best.ckpt,
# bank_summary_*.md in the run folder; docs/architecture.md, model.bank).
# Generated from experiments/axes.yaml (axis regression): edit there, then run experiments/generate.py.
extends: [../multiview_gibson.yaml]
model:
  bank:
    "w0_0": {regression_weight: 0.0}
    "w0_1": {regression_weight: 0.1}
    "w0_5": {regression_weight: 0.5}
    "w1_0": {regression_weight: 1.0}
    "w2_0": {regression_weight: 2.0}
