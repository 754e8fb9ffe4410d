# Layer-count ablation, MoE range [24], multiview, Gibson: paper IoU* / AUC 0.69 / 0.66.
extends: [../../multiview_gibson.yaml]
model:
  layers: "24"
