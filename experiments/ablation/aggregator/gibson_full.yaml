# Aggregator ablation (multiview, gibson), full: Co-VGGT: MoE, [e_i, e_j, |e_i-e_j|, e_i*e_j]; paper IoU* / AUC 0.74 / 0.73.
extends: [../../multiview_gibson.yaml]
model:
  pair_features: full
