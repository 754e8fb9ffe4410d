# Aggregator ablation (multiview, gibson), product: MoE, [e_i, e_j, e_i*e_j]; paper IoU* / AUC 0.71 / 0.70.
extends: [../../multiview_gibson.yaml]
model:
  pair_features: product
