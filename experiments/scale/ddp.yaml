# Multi-GPU data parallel on one machine (Lightning DDP). Compose after any experiment:
#   python -m covis_lightning fit -c experiments/pairwise_gibson.yaml -c experiments/scale/ddp.yaml
# data.batch_size is PER DEVICE: the paper's global batch of 32 pairs on 4 GPUs is
#   --data.batch_size 8   (global batch = batch_size x devices x num_nodes).
# Validation / test metrics are exact: every labelled pair is scored once (see docs/reliability.md).
trainer:
  accelerator: gpu
  devices: -1            # every visible GPU (CUDA_VISIBLE_DEVICES picks them)
  num_nodes: 1
  strategy:
    class_path: lightning.pytorch.strategies.DDPStrategy
    init_args:
      # the frozen backbone has no gradients; every head parameter is used in every step
      find_unused_parameters: false
      static_graph: false
  sync_batchnorm: false  # the model has no BatchNorm
  use_distributed_sampler: true
