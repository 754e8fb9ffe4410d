# Layer-count ablation, MoE range [1,12], multiview, Gibson: paper IoU* / AUC 0.53 / 0.50.
extends: [../../multiview_gibson.yaml]
model:
  layers: "1-12"
