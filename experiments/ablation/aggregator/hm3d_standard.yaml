# Aggregator ablation (multiview, hm3d), standard: full feature, no MoE (layer logits averaged); paper IoU* / AUC 0.72 / 0.70.
extends: [../../multiview_hm3d.yaml]
model:
  head: standard
  pair_features: full
