# Aggregator ablation (paper Table 5), multiview Gibson: pair features x (MoE | standard averaging).
# Start: wandb sweep sweeps/aggregators.yaml ; then wandb agent ENTITY/PROJECT/SWEEP_ID
name: aggregators
method: grid
metric:
  name: val/auc_per_graph
  goal: maximize
parameters:
  model.pair_features:
    values: ["simple", "product", "absolute", "full"]
  model.head:
    values: ["moe", "standard"]
command:
  - ${env}
  - python
  - -m
  - covis_lightning
  - fit
  - -c
  - experiments/multiview_gibson.yaml
  - -c
  - experiments/base/wandb.yaml
  - ${args}
