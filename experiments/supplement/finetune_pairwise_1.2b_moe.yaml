# Supplement fine-tuning, pairwise Gibson: Co-VGGT (MoE head) + whole VGGT backbone trainable (1.2B); paper IoU* / AUC 0.91 / 0.88.
# Needs several GPUs: compose with experiments/scale/fsdp.yaml.
extends: [../pairwise_gibson.yaml]
model:
  finetune_blocks: all
  gradient_checkpointing: true
  lr: 1.0e-5
  weight_decay: 1.0e-5
