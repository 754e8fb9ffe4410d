# Table 5 right (cross-domain transfer): one run per row file of axis 'cross_domain' (generated from experiments/axes.yaml).
# Start: wandb sweep sweeps/cross_domain.yaml ; then wandb agent ENTITY/co-vggt/SWEEP_ID
name: cross_domain
project: co-vggt
program: covis_lightning
method: grid
metric:
  name: val/auc_per_graph
  goal: maximize
parameters:
  config:
    values:
    - experiments/cross_domain/pairwise_gibson_to_hm3d.yaml
    - experiments/cross_domain/multiview_gibson_to_hm3d.yaml
    - experiments/cross_domain/pairwise_hm3d_to_gibson.yaml
    - experiments/cross_domain/multiview_hm3d_to_gibson.yaml
command:
- ${env}
- ${interpreter}
- -m
- ${program}
- fit
- -c
- experiments/base/wandb.yaml
- ${args}
