# Zero-shot layer ablation (paper Table 7), multiview Gibson. Zero-shot has nothing to fit: `validate`.
# Start: wandb sweep sweeps/zero_shot_layers_multiview.yaml ; then wandb agent ENTITY/PROJECT/SWEEP_ID
name: zero_shot_layers_multiview
method: grid
metric:
  name: val/auc_per_graph
  goal: maximize
parameters:
  model.layers:
    values: ["1-24", "4-24", "9-24", "14-24", "16-24", "19-24", "21-24", "24"]
command:
  - ${env}
  - python
  - -m
  - covis_lightning
  - validate
  - -c
  - experiments/multiview_gibson_zero_shot.yaml
  - -c
  - experiments/base/wandb.yaml
  - ${args}
