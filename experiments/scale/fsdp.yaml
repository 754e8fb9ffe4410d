# Full fine-tuning of VGGT-1B (1.2B parameters) with FSDP: parameters, gradients and AdamW state are
# sharded across GPUs; each transformer block is one FSDP unit and is recomputed in backward
# (activation checkpointing). Compose after a fine-tuning experiment:
#   python -m covis_lightning fit -c experiments/supplement/finetune_multiview_1.2b_moe.yaml \
#          -c experiments/scale/fsdp.yaml
# Checkpoints are written sharded (a folder per checkpoint, no gather on rank 0). The CLI's
# --ckpt_path (and --ckpt_path last) reads single-file checkpoints only and refuses a folder: for a
# run you may need to resume, set state_dict_type: full (one file, gathered on rank 0).
# FSDP needs CUDA (NCCL): on CPU the CLI stops with one clear error (tests/reliability/test_scale_configs.py).
trainer:
  accelerator: gpu
  devices: -1
  precision: bf16-mixed
  strategy:
    class_path: lightning.pytorch.strategies.FSDPStrategy
    init_args:
      sharding_strategy: FULL_SHARD
      # One FSDP unit and one checkpointed region per VGGT block (frame, global and DINOv2 blocks
      # all use this class); the small Co-VGGT head stays in the root unit.
      auto_wrap_policy: [covis_lightning.backbone.blocks.Block]
      activation_checkpointing_policy: [covis_lightning.backbone.blocks.Block]
      state_dict_type: sharded
      cpu_offload: false
model:
  finetune_blocks: all
  # FSDP checkpoints the blocks itself; the module's own per-block checkpointing would recompute twice
  gradient_checkpointing: false
  lr: 1.0e-5
  weight_decay: 1.0e-5
