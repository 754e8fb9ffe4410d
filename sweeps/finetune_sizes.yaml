# Supplement Table S4 (VGGT fine-tuning, Gibson): one run per row file of axis 'finetune' (generated from experiments/axes.yaml).
# Start: wandb sweep sweeps/finetune_sizes.yaml ; then wandb agent ENTITY/co-vggt/SWEEP_ID
# Not swept (they need experiments/scale/fsdp.yaml, see docs/reproduce.md): supplement/finetune_multiview_1.2b_mlp.yaml, supplement/finetune_pairwise_1.2b_mlp.yaml, supplement/finetune_multiview_1.2b_moe.yaml, supplement/finetune_pairwise_1.2b_moe.yaml
name: finetune_sizes
project: co-vggt
program: covis_lightning
method: grid
metric:
  name: val/auc_per_graph
  goal: maximize
parameters:
  config:
    values:
    - experiments/supplement/finetune_multiview_80m_mlp.yaml
    - experiments/supplement/finetune_pairwise_80m_mlp.yaml
    - experiments/supplement/finetune_multiview_175m_mlp.yaml
    - experiments/supplement/finetune_pairwise_175m_mlp.yaml
    - experiments/supplement/finetune_multiview_335m_mlp.yaml
    - experiments/supplement/finetune_pairwise_335m_mlp.yaml
command:
- ${env}
- ${interpreter}
- -m
- ${program}
- fit
- -c
- experiments/base/wandb.yaml
- ${args}
