# Layer-count ablation, MoE range [1,12], pairwise, Gibson: paper IoU* / AUC 0.30 / 0.11.
extends: [../../pairwise_gibson.yaml]
model:
  layers: "1-12"
