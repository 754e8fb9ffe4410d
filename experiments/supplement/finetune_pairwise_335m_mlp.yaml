# Supplement fine-tuning, pairwise Gibson: VGGT fine-tuned (335M: last 13 blocks), MLP head on layer 24: paper IoU* / AUC 0.81 / 0.74.
# Generated from experiments/axes.yaml (axis finetune): edit there, then run experiments/generate.py.
extends: [../pairwise_gibson.yaml, ../base/finetune.yaml]
model:
  head: "single"
  layers: "24"
  finetune_blocks: 13
