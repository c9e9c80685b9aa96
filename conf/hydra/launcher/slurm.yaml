# A SLURM cluster (the submitit launcher), one GPU per job: endovo-train -m hydra/launcher=slurm loss.beta=10,100,auto
# Extends the plugin's own `submitit_slurm` config (still selectable as hydra/launcher=submitit_slurm, plugin defaults).
# Adapt to the cluster on the command line, e.g. hydra.launcher.partition=a100 hydra.launcher.account=mylab
# hydra.launcher.timeout_min=1440; sbatch scripts and logs go to <sweep dir>/.submitit/<job id>/. Jobs on other nodes
# need a reachable MLflow server (tracking.uri=http://<host>:<port>) and a data_root on a shared file system.
defaults:
  - submitit_slurm
  - _self_

partition: gpu         # the cluster's GPU partition (names differ between clusters)
timeout_min: 240       # wall-clock limit per job: the paper profile trains in a few GPU hours
nodes: 1
tasks_per_node: 1      # one training process per job (multi-GPU DDP is trainer=ddp, not the launcher)
gpus_per_node: 1
cpus_per_task: 8       # data loading and shape-from-shading preprocessing
mem_gb: 32
array_parallelism: 16  # jobs of one sweep running at once
max_num_timeout: 0     # no automatic requeue on timeout; rerun with resume=true instead
