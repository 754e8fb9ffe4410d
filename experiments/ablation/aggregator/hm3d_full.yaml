# Aggregator ablation (multiview, hm3d), full: Co-VGGT: MoE, [e_i, e_j, |e_i-e_j|, e_i*e_j]; paper IoU* / AUC 0.76 / 0.74.
extends: [../../multiview_hm3d.yaml]
model:
  pair_features: full
