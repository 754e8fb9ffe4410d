# Strength-regression branch (supplement): weight of the MSE term next to BCE (0 = off).
# Start: wandb sweep sweeps/regression_weight.yaml ; then wandb agent ENTITY/PROJECT/SWEEP_ID
name: regression_weight
method: grid
metric:
  name: val/auc_per_graph
  goal: maximize
parameters:
  model.regression_weight:
    values: [0.0, 0.1, 0.5, 1.0, 2.0]
command:
  - ${env}
  - python
  - -m
  - covis_lightning
  - fit
  - -c
  - experiments/supplement/regression_pairwise.yaml
  - -c
  - experiments/base/wandb.yaml
  - ${args}
