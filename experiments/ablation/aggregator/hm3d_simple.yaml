# Aggregator ablation (multiview, hm3d), simple: full MoE, [e_i, e_j]; paper IoU* / AUC 0.69 / 0.70.
extends: [../../multiview_hm3d.yaml]
model:
  pair_features: simple
