# Layer-count ablation, MoE range [19,24], multiview, Gibson: paper IoU* / AUC 0.71 / 0.70.
# Generated from experiments/axes.yaml (axis layers): edit there, then run experiments/generate.py.
extends: [../../multiview_gibson.yaml]
model:
  layers: "19-24"
