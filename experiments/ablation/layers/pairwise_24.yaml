# Layer-count ablation, MoE range [24], pairwise, Gibson: paper IoU* / AUC 0.82 / 0.74.
extends: [../../pairwise_gibson.yaml]
model:
  layers: "24"
