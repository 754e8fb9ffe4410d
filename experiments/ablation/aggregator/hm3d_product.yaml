# Aggregator ablation (multiview, hm3d), product: MoE, [e_i, e_j, e_i*e_j]; paper IoU* / AUC 0.72 / 0.71.
extends: [../../multiview_hm3d.yaml]
model:
  pair_features: product
