# Layer-count ablation, MoE range [21,24], multiview, Gibson: paper IoU* / AUC 0.70 / 0.67.
extends: [../../multiview_gibson.yaml]
model:
  layers: "21-24"
