# Supplement, multiview Gibson: Co-VGGT + strength regression branch; paper IoU* / AUC 0.74 / 0.72.
# MSE on the sigmoid strength, weighted with BCE.
extends: [../multiview_gibson.yaml]
model:
  regression_weight: 1.0
