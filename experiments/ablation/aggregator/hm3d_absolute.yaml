# Aggregator ablation (multiview, hm3d), absolute: MoE, [e_i, e_j, |e_i-e_j|]; paper IoU* / AUC 0.73 / 0.72.
extends: [../../multiview_hm3d.yaml]
model:
  pair_features: absolute
