# Log to Weights & Biases (used by every sweep). WANDB_MODE=offline / disabled work as usual.
trainer:
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    prior_init_args: discard  # not the CSV logger's name "covis": every sweep run would carry it
    init_args:
      project: co-vggt
      save_dir: runs
