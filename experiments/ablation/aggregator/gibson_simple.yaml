# Aggregator ablation (multiview, gibson), simple: full MoE, [e_i, e_j]; paper IoU* / AUC 0.67 / 0.70.
extends: [../../multiview_gibson.yaml]
model:
  pair_features: simple
