# Layer-count ablation (paper Table 6 left), pairwise Gibson: MoE layer range.
# Start: wandb sweep sweeps/layers_pairwise.yaml ; then wandb agent ENTITY/PROJECT/SWEEP_ID
name: layers_pairwise
method: grid
metric:
  name: val/auc_per_graph
  goal: maximize
parameters:
  model.layers:
    values: ["1-24", "14-24", "19-24", "21-24", "24", "1-12"]
command:
  - ${env}
  - python
  - -m
  - covis_lightning
  - fit
  - -c
  - experiments/pairwise_gibson.yaml
  - -c
  - experiments/base/wandb.yaml
  - ${args}
