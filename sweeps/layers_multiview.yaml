# Layer-count ablation (paper Table 6 left), multiview Gibson: MoE layer range.
# Start: wandb sweep sweeps/layers_multiview.yaml ; then wandb agent ENTITY/PROJECT/SWEEP_ID
name: layers_multiview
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
  - experiments/multiview_gibson.yaml
  - -c
  - experiments/base/wandb.yaml
  - ${args}
