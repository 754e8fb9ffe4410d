# Table 4 (aggregator ablation, multiview): one run per row file of axis 'aggregator' (generated from experiments/axes.yaml).
# Start: wandb sweep sweeps/aggregators.yaml ; then wandb agent ENTITY/co-vggt/SWEEP_ID
name: aggregators
project: co-vggt
program: covis_lightning
method: grid
metric:
  name: val/auc_per_graph
  goal: maximize
parameters:
  config:
    values:
    - experiments/ablation/aggregator/gibson_simple.yaml
    - experiments/ablation/aggregator/hm3d_simple.yaml
    - experiments/ablation/aggregator/gibson_product.yaml
    - experiments/ablation/aggregator/hm3d_product.yaml
    - experiments/ablation/aggregator/gibson_absolute.yaml
    - experiments/ablation/aggregator/hm3d_absolute.yaml
    - experiments/ablation/aggregator/gibson_standard.yaml
    - experiments/ablation/aggregator/hm3d_standard.yaml
    - experiments/ablation/aggregator/gibson_full.yaml
    - experiments/ablation/aggregator/hm3d_full.yaml
command:
- ${env}
- ${interpreter}
- -m
- ${program}
- fit
- -c
- experiments/base/wandb.yaml
- ${args}
