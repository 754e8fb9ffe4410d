# Multi-node DDP under SLURM (Lightning reads SLURM_* variables; launch with srun, one task per GPU):
#   #SBATCH --nodes=2 --ntasks-per-node=4 --gpus-per-node=4 --signal=SIGUSR1@120 --requeue
#   srun python -m covis_lightning fit -c experiments/pairwise_hm3d.yaml -c experiments/scale/multinode.yaml \
#        --ckpt_path last
# devices must equal --ntasks-per-node and num_nodes must equal --nodes.
# Without SLURM (torchrun or manual): set MASTER_ADDR, MASTER_PORT, NODE_RANK, WORLD_SIZE and launch
# the same command on every node; Lightning's LightningEnvironment picks them up.
# SIGUSR1 (sent by SLURM 120 s before the time limit) saves a checkpoint and requeues the job; the
# requeued job resumes from it with --ckpt_path last (docs/reliability.md).
trainer:
  accelerator: gpu
  devices: 4
  num_nodes: 2
  strategy:
    class_path: lightning.pytorch.strategies.DDPStrategy
    init_args:
      find_unused_parameters: false
  use_distributed_sampler: true
  plugins:
    - class_path: lightning.pytorch.plugins.environments.SLURMEnvironment
      init_args:
        auto_requeue: true
        requeue_signal: SIGUSR1
