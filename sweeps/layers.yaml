# Table 5 left (layer-count ablation, Gibson): one run per row file of axis 'layers' (generated from experiments/axes.yaml).
# Start: wandb sweep sweeps/layers.yaml ; then wandb agent ENTITY/co-vggt/SWEEP_ID
name: layers
project: co-vggt
program: covis_lightning
method: grid
metric:
  name: val/auc_per_graph
  goal: maximize
parameters:
  config:
    values:
    - experiments/ablation/layers/multiview_1-24.yaml
    - experiments/ablation/layers/pairwise_1-24.yaml
    - experiments/ablation/layers/multiview_14-24.yaml
    - experiments/ablation/layers/pairwise_14-24.yaml
    - experiments/ablation/layers/multiview_19-24.yaml
    - experiments/ablation/layers/pairwise_19-24.yaml
    - experiments/ablation/layers/multiview_21-24.yaml
    - experiments/ablation/layers/pairwise_21-24.yaml
    - experiments/ablation/layers/multiview_24.yaml
    - experiments/ablation/layers/pairwise_24.yaml
    - experiments/ablation/layers/multiview_1-12.yaml
    - experiments/ablation/layers/pairwise_1-12.yaml
command:
- ${env}
- ${interpreter}
- -m
- ${program}
- fit
- -c
- experiments/base/wandb.yaml
- ${args}
