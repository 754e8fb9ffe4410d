# Fine-tuning VGGT (supplement A.5): lr = wd = 1e-5 "to avoid disrupting the weights", and the
# trainable backbone blocks recomputed in backward (gradient checkpointing) so they fit in memory.
# Compose after a row; the row says which blocks train (model.finetune_blocks) and which head.
# All 1.2B parameters: add experiments/scale/fsdp.yaml last (it shards and checkpoints per block).
model:
  gradient_checkpointing: true
  lr: 1.0e-5
  weight_decay: 1.0e-5
