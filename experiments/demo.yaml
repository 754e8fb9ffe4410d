# Embedded demo: no download, a few minutes on 2 CPU cores (figures: docs/demo.md).
#   python -m covis_lightning fit -c experiments/demo.yaml
# Trains a small Co-VGGT head (MoE over all 4 layers) on a tiny randomly initialised VGGT-style
# backbone, on procedurally generated indoor houses written to data/demo/ on first use (the real
# Co-VisiON layout; ~2 min, once). Validation houses are disjoint from training houses.
# Baselines on the same validation graphs:
#   python -m covis_lightning validate -c experiments/demo.yaml --model.head zero_shot
# (all-positive: IoU* = AUC = the mean positive rate of the validation graphs; docs/demo.md).
# Test stage + report (RUN_DIR/analysis/report.md with figures):
#   python -m covis_lightning test -c experiments/demo.yaml --ckpt_path runs/demo/version_0/checkpoints/last.ckpt
seed_everything: 2026
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 8           # ~35 s per epoch on 2 cores; the best epoch (val AUC) is checkpointed
  log_every_n_steps: 20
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
  lr: 1.0e-3              # 3e-3 makes val AUC swing from epoch to epoch on this small set
  weight_decay: 1.0e-4
  scheduler: plateau      # lr x0.3 after an epoch without a better val AUC: steadier late epochs
  plateau_patience: 1
  plateau_factor: 0.3
  gradient_checkpointing: false   # nothing to save on a frozen tiny backbone; checkpointing only costs time
data:
  mode: pairwise
  train_roots: [data/demo/gvgg]
  split_file: data/demo/splits/demo_gibson.json   # scene-disjoint 80/20, written with the root
  synthetic_if_missing: true
  synthetic_size: 64      # rendered at 64 px, fed at image_size 56 (4 x 4 patches of 14 px)
  synthetic_options:      # covis_lightning.data.synthetic.SyntheticConfig fields
    gibson_scenes: 240    # 240 houses x 2 camera samplings x 1-2 floors: ~700 graphs, ~11k pairs
    gibson_versions: 2    # -> ~146 validation graphs (48 houses); 80 houses overfit (docs/demo.md)
  image_size: 56
  batch_size: 32
  num_workers: 0          # images are tiny; worker processes cost more than they save on 2 cores
  cache_dir: data/demo/cache
  swap_pairs: true
  hflip: true
