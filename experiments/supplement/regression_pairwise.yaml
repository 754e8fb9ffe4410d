# Supplement, pairwise Gibson: Co-VGGT + strength regression branch; paper IoU* / AUC 0.84 / 0.81.
# MSE on the sigmoid strength, weighted with BCE.
extends: [../pairwise_gibson.yaml]
model:
  regression_weight: 1.0
