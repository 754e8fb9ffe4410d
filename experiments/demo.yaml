# Embedded demo: no download, a few minutes on 2 CPU cores.
#   python -m covis_lightning fit -c experiments/demo.yaml
# Trains a small Co-VGGT head (MoE over all 4 layers) on a tiny randomly initialised VGGT-style
# backbone, on procedurally generated indoor scenes written to data/synthetic/ on first use
# (the real Co-VisiON layout). Validation scenes are disjoint from training scenes.
# Baselines on the same validation scenes:
#   python -m covis_lightning validate -c experiments/demo.yaml --model.head zero_shot
seed_everything: 2026
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 20
  log_every_n_steps: 5
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs
      name: demo
model:
  backbone: tiny          # conv patch embed, embed_dim 64, depth 4; random init (weights: null)
  weights: null
  layers: all
  head: moe
  pair_features: full
  proj_dim: 64            # the paper's 256 / 8 queries is ~7.5M parameters; 64 / 4 trains fast on CPU
  num_queries: 4
  summary_heads: 4
  lr: 3.0e-3
  weight_decay: 1.0e-4
  gradient_checkpointing: false
data:
  mode: pairwise
  train_roots: [data/synthetic/gvgg]
  split_file: data/synthetic/splits/demo_gibson.json
  synthetic_if_missing: true
  synthetic_size: 64
  image_size: 56
  batch_size: 32
  cache_dir: data/synthetic/cache
  swap_pairs: true
  hflip: true
