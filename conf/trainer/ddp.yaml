# Data-parallel over the processes torchrun starts, one per GPU (or CPU processes with gloo):
#   torchrun --standalone --nproc_per_node=2 $(which endovo-train) trainer=ddp profile=smoke
# profile.train.batch_size stays the global batch: each of N processes trains on batch_size / N windows of
# the same epoch order as one process. Only rank 0 tracks the run in MLflow, prints and writes checkpoints.
# BatchNorm uses each process's own batch statistics, so N processes match one to within a tolerance.
device: auto            # auto: cuda:<LOCAL_RANK> when CUDA is there, else cpu; cuda likewise per local rank
num_workers: 0          # DataLoader workers per process
deterministic: false    # torch.use_deterministic_algorithms (slower; bit-reproducible on one machine)
distributed: true
backend: auto           # torch.distributed backend: auto = nccl on CUDA, gloo on CPU
