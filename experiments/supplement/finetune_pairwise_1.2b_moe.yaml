# Supplement fine-tuning, pairwise Gibson: Co-VGGT (MoE head) + whole VGGT backbone trainable (1.2B): paper IoU* / AUC 0.91 / 0.88.
# All 1.2B parameters train: run with -c experiments/scale/fsdp.yaml after this file (several GPUs).
# Generated from experiments/axes.yaml (axis finetune): edit there, then run experiments/generate.py.
extends: [../pairwise_gibson.yaml, ../base/finetune.yaml]
model:
  head: "moe"
  layers: "1-24"
  finetune_blocks: "all"
