# Table 6 and supplement Table S1 (zero-shot layer ablation): one run per row file of axis 'zero_shot_layers' (generated from experiments/axes.yaml).
# Start: wandb sweep sweeps/zero_shot_layers.yaml ; then wandb agent ENTITY/co-vggt/SWEEP_ID
name: zero_shot_layers
project: co-vggt
program: covis_lightning
method: grid
metric:
  name: val/auc_per_graph
  goal: maximize
parameters:
  config:
    values:
    - experiments/zero_shot_layers/gibson_multiview_1-24.yaml
    - experiments/zero_shot_layers/gibson_pairwise_1-24.yaml
    - experiments/zero_shot_layers/hm3d_multiview_1-24.yaml
    - experiments/zero_shot_layers/hm3d_pairwise_1-24.yaml
    - experiments/zero_shot_layers/gibson_multiview_4-24.yaml
    - experiments/zero_shot_layers/gibson_pairwise_4-24.yaml
    - experiments/zero_shot_layers/hm3d_multiview_4-24.yaml
    - experiments/zero_shot_layers/hm3d_pairwise_4-24.yaml
    - experiments/zero_shot_layers/gibson_multiview_9-24.yaml
    - experiments/zero_shot_layers/gibson_pairwise_9-24.yaml
    - experiments/zero_shot_layers/hm3d_multiview_9-24.yaml
    - experiments/zero_shot_layers/hm3d_pairwise_9-24.yaml
    - experiments/zero_shot_layers/gibson_multiview_14-24.yaml
    - experiments/zero_shot_layers/gibson_pairwise_14-24.yaml
    - experiments/zero_shot_layers/hm3d_multiview_14-24.yaml
    - experiments/zero_shot_layers/hm3d_pairwise_14-24.yaml
    - experiments/zero_shot_layers/gibson_multiview_16-24.yaml
    - experiments/zero_shot_layers/gibson_pairwise_16-24.yaml
    - experiments/zero_shot_layers/hm3d_multiview_16-24.yaml
    - experiments/zero_shot_layers/hm3d_pairwise_16-24.yaml
    - experiments/zero_shot_layers/gibson_multiview_19-24.yaml
    - experiments/zero_shot_layers/gibson_pairwise_19-24.yaml
    - experiments/zero_shot_layers/hm3d_multiview_19-24.yaml
    - experiments/zero_shot_layers/hm3d_pairwise_19-24.yaml
    - experiments/zero_shot_layers/gibson_multiview_21-24.yaml
    - experiments/zero_shot_layers/gibson_pairwise_21-24.yaml
    - experiments/zero_shot_layers/hm3d_multiview_21-24.yaml
    - experiments/zero_shot_layers/hm3d_pairwise_21-24.yaml
    - experiments/zero_shot_layers/gibson_multiview_24.yaml
    - experiments/zero_shot_layers/gibson_pairwise_24.yaml
    - experiments/zero_shot_layers/hm3d_multiview_24.yaml
    - experiments/zero_shot_layers/hm3d_pairwise_24.yaml
command:
- ${env}
- ${interpreter}
- -m
- ${program}
- validate
- -c
- experiments/base/wandb.yaml
- ${args}
