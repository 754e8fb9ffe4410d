# Layer-count ablation, MoE range [19,24], multiview, Gibson: paper IoU* / AUC 0.71 / 0.70.
extends: [../../multiview_gibson.yaml]
model:
  layers: "19-24"
