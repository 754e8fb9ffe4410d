# Aggregator ablation (multiview, gibson), absolute: MoE, [e_i, e_j, |e_i-e_j|]; paper IoU* / AUC 0.74 / 0.71.
extends: [../../multiview_gibson.yaml]
model:
  pair_features: absolute
