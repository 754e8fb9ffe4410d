# Layer-count ablation, MoE range [14,24], multiview, Gibson: paper IoU* / AUC 0.74 / 0.72.
extends: [../../multiview_gibson.yaml]
model:
  layers: "14-24"
