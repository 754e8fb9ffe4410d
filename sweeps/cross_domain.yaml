# Cross-domain transfer (paper Table 6 right): each value is a config composed after the base one.
# Start: wandb sweep sweeps/cross_domain.yaml ; then wandb agent ENTITY/PROJECT/SWEEP_ID
name: cross_domain
method: grid
metric:
  name: val/auc_per_graph
  goal: maximize
parameters:
  config:
    values: ["experiments/cross_domain/pairwise_gibson_to_hm3d.yaml", "experiments/cross_domain/pairwise_hm3d_to_gibson.yaml", "experiments/cross_domain/multiview_gibson_to_hm3d.yaml", "experiments/cross_domain/multiview_hm3d_to_gibson.yaml"]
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
