# Supplement Table S5 (strength regression branch, Gibson): one run per row file of axis 'regression' (generated from experiments/axes.yaml).
# Start: wandb sweep sweeps/regression_weight.yaml ; then wandb agent ENTITY/co-vggt/SWEEP_ID
name: regression_weight
project: co-vggt
program: covis_lightning
method: grid
metric:
  name: val/auc_per_graph
  goal: maximize
parameters:
  config:
    values:
    - experiments/supplement/regression_multiview.yaml
    - experiments/supplement/regression_pairwise.yaml
  model.regression_weight:
    values:
    - 0.0
    - 0.1
    - 0.5
    - 1.0
    - 2.0
command:
- ${env}
- ${interpreter}
- -m
- ${program}
- fit
- -c
- experiments/base/wandb.yaml
- ${args}
