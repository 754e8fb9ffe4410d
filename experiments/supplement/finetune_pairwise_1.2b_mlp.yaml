# Supplement fine-tuning, pairwise Gibson: VGGT fine-tuned (1.2B: all blocks), MLP head on layer 24: paper IoU* / AUC 0.84 / 0.81.
# All 1.2B parameters train: run with -c experiments/scale/fsdp.yaml after this file (several GPUs).
# Generated from experiments/axes.yaml (axis finetune): edit there, then run experiments/generate.py.
extends: [../pairwise_gibson.yaml, ../base/finetune.yaml]
model:
  head: "single"
  layers: "24"
  finetune_blocks: "all"
