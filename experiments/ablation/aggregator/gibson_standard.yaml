# Aggregator ablation (multiview, gibson), standard: full feature, no MoE (layer logits averaged); paper IoU* / AUC 0.69 / 0.68.
extends: [../../multiview_gibson.yaml]
model:
  head: standard
  pair_features: full
