# Supplement fine-tuning, pairwise Gibson: VGGT fine-tuned (80M: last 3 blocks), MLP head on layer 24; paper IoU* / AUC 0.80 / 0.72.
# No MoE; lr / wd 1e-5 (supplement).
extends: [../pairwise_gibson.yaml]
model:
  head: single
  layers: "24"
  finetune_blocks: 3
  gradient_checkpointing: true
  lr: 1.0e-5
  weight_decay: 1.0e-5
