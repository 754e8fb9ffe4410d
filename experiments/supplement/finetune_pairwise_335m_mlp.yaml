# Supplement fine-tuning, pairwise Gibson: VGGT fine-tuned (335M: last 13 blocks), MLP head on layer 24; paper IoU* / AUC 0.81 / 0.74.
# No MoE; lr / wd 1e-5 (supplement).
extends: [../pairwise_gibson.yaml]
model:
  head: single
  layers: "24"
  finetune_blocks: 13
  gradient_checkpointing: true
  lr: 1.0e-5
  weight_decay: 1.0e-5
