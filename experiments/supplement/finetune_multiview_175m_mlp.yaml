# Supplement fine-tuning, multiview Gibson: VGGT fine-tuned (175M: last 7 blocks), MLP head on layer 24: paper IoU* / AUC 0.72 / 0.69.
# Generated from experiments/axes.yaml (axis finetune): edit there, then run experiments/generate.py.
extends: [../multiview_gibson.yaml, ../base/finetune.yaml]
model:
  head: "single"
  layers: "24"
  finetune_blocks: 7
