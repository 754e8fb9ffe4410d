# Log to Weights & Biases (used by every sweep). WANDB_MODE=offline / disabled work as usual.
trainer:
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: co-vggt
      save_dir: runs
