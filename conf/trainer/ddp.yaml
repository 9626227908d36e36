# Multi-GPU / multi-node. Inside a Hydra multirun prefer strategy=ddp_spawn: plain DDP
# re-launches sys.argv. For SLURM: num_nodes=N with hydra/launcher=submitit_slurm.
defaults:
  - gpu
  - _self_
devices: -1
num_nodes: 1
strategy: ddp
sync_batchnorm: true
use_distributed_sampler: true
