# Supplement fine-tuning, multiview Gibson: VGGT fine-tuned (175M: last 7 blocks), MLP head on layer 24; paper IoU* / AUC 0.72 / 0.69.
# No MoE; lr / wd 1e-5 (supplement).
extends: [../multiview_gibson.yaml]
model:
  head: single
  layers: "24"
  finetune_blocks: 7
  gradient_checkpointing: true
  lr: 1.0e-5
  weight_decay: 1.0e-5
