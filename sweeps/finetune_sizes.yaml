# Fine-tuning ablation (supplement): last k VGGT blocks trainable (3 ~ 80M, 7 ~ 175M, 13 ~ 335M, all ~ 1.2B), MLP head.
# Start: wandb sweep sweeps/finetune_sizes.yaml ; then wandb agent ENTITY/PROJECT/SWEEP_ID
name: finetune_sizes
method: grid
metric:
  name: val/auc_per_graph
  goal: maximize
parameters:
  model.finetune_blocks:
    values: [3, 7, 13, "all"]
command:
  - ${env}
  - python
  - -m
  - covis_lightning
  - fit
  - -c
  - experiments/supplement/finetune_pairwise_80m_mlp.yaml
  - -c
  - experiments/base/wandb.yaml
  - ${args}
