# One process: CPU, or the GPU when there is one.
device: auto            # auto, cpu, cuda, cuda:1 ...
num_workers: 0          # DataLoader workers: the RGB-D caches are memory-mapped, so 0 is usually fastest
deterministic: false    # torch.use_deterministic_algorithms (slower; bit-reproducible on one machine)
distributed: false      # true: DistributedDataParallel under torchrun (trainer=ddp)
