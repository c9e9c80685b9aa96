"""Data-parallel training under torchrun (DistributedDataParallel): the pieces `endovo.train` needs.

Semantics, chosen so that N processes train like one:
- The global batch is `batch_size` windows, as in one process. Every rank draws the same epoch order (the
  same seeded generators as one process), cuts it into the same global batches, and takes its contiguous
  shard of each: batch_size / world_size windows per rank (shard sizes differ by at most one when it does not
  divide). Each rank's loss is weighted by shard size x world_size / global batch size before backward, so
  DDP's gradient average is exactly the gradient of the global batch's mean loss, even for uneven shards.
- Epoch loss sums and counts are all-reduced, so every rank reports the same training loss; validation runs
  on rank 0 (whose weights and BatchNorm statistics are the ones checkpointed) and is broadcast.
- BatchNorm normalises with each rank's own batch statistics (SyncBatchNorm is CUDA-only and costly), so
  with BatchNorm in train mode N processes match one only to within a tolerance, not bit for bit.
- Dropout draws from a per-rank stream reseeded every epoch from (seed, epoch, rank): ranks differ from
  each other, and a resumed run follows the same path as an uninterrupted one without storing every rank's
  random state.

Nothing here imports Hydra or MLflow. With one process (`Context.single`) every collective is a no-op.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader

TORCHRUN_VARIABLES = ("RANK", "WORLD_SIZE", "LOCAL_RANK")


@dataclass(frozen=True)
class Context:
    """Where this process stands in the job; world_size 1 means no process group."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device
    owns_group: bool = False

    @classmethod
    def single(cls, device: torch.device) -> Context:
        return cls(rank=0, world_size=1, local_rank=0, device=device)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        """Whether collectives are needed (a job of one process needs none)."""
        return self.world_size > 1


def torchrun_env() -> tuple[int, int, int]:
    """(rank, world_size, local_rank) from the variables torchrun sets; a clear error when they are missing."""
    missing = [name for name in TORCHRUN_VARIABLES if name not in os.environ]
    if missing:
        raise RuntimeError(
            f"distributed training needs torchrun's environment ({', '.join(missing)} not set): launch with "
            "torchrun --nproc_per_node=N $(which endovo-train) trainer=ddp ..."
        )
    return int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"]), int(os.environ["LOCAL_RANK"])


def rank_device(name: str, local_rank: int) -> torch.device:
    """One GPU per local rank under "auto" or "cuda" (when CUDA is there); an explicit device as given."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        return torch.device("cuda", local_rank)
    return torch.device(name)


def resolve_backend(backend: str, device: torch.device) -> str:
    """ "auto": NCCL for CUDA devices, gloo otherwise."""
    if backend != "auto":
        return backend
    return "nccl" if device.type == "cuda" else "gloo"


def setup(backend: str, device_name: str) -> Context:
    """Join the process group torchrun describes (or reuse one already initialised) and pick this rank's device."""
    rank, world_size, local_rank = torchrun_env()
    device = rank_device(device_name, local_rank)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    owns = not dist.is_initialized()
    if owns:
        dist.init_process_group(backend=resolve_backend(backend, device), rank=rank, world_size=world_size)
    return Context(rank=rank, world_size=world_size, local_rank=local_rank, device=device, owns_group=owns)


def teardown(ctx: Context) -> None:
    """Leave the process group if `setup` created it (a caller's group stays theirs)."""
    if ctx.owns_group and dist.is_initialized():
        dist.destroy_process_group()


def wrap(model: nn.Module, ctx: Context) -> nn.Module:
    """DistributedDataParallel around `model` in a job (rank 0's weights are broadcast); the model itself alone."""
    if not ctx.active:
        return model
    device_ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(model, device_ids=device_ids)


def global_batches(length: int, batch_size: int, generator: torch.Generator, drop_last: bool) -> list[list[int]]:
    """The batches of indices that DataLoader(shuffle=True, generator=generator) would yield over `length` items.

    Drawn through a DataLoader over the indices themselves, so the generator is consumed exactly as the data
    loader of one process consumes it: one process keeps its sample order, and every rank agrees on it.
    """
    indices = DataLoader(
        range(length), batch_size=batch_size, shuffle=True, generator=generator, drop_last=drop_last, collate_fn=list
    )
    return [list(batch) for batch in indices]


def shard(batch: Sequence[int], rank: int, world_size: int) -> list[int]:
    """This rank's contiguous part of a global batch (sizes differ by at most one); refuses an empty part,
    since every rank must take part in every step."""
    if len(batch) < world_size:
        raise ValueError(f"a batch of {len(batch)} windows cannot be split over {world_size} processes")
    base, extra = divmod(len(batch), world_size)
    start = rank * base + min(rank, extra)
    return list(batch[start : start + base + (1 if rank < extra else 0)])


def shard_weight(local: int, global_size: int, world_size: int) -> float:
    """Factor on a rank's mean loss that makes DDP's gradient average the global batch's mean-loss gradient."""
    if local == global_size:
        return 1.0
    return local * world_size / global_size


def epoch_seed(seed: int, epoch: int, rank: int) -> int:
    """The seed of a rank's random stream (dropout) in an epoch: distinct per rank, fixed per (seed, epoch)."""
    return (seed * 1_000_003 + epoch * 10_007 + rank) % 2**63


def all_sum(values: Sequence[float], ctx: Context) -> np.ndarray:
    """Element-wise sum over ranks, in float64 (the values themselves with one process)."""
    array = np.asarray(values, dtype=np.float64)
    if not ctx.active:
        return array
    tensor = torch.from_numpy(array.copy()).to(_collective_device(ctx))
    dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
    return tensor.cpu().numpy()


def from_main(values: Sequence[float], ctx: Context) -> tuple[float, ...]:
    """Rank 0's values on every rank."""
    if not ctx.active:
        return tuple(float(v) for v in values)
    tensor = torch.tensor(list(values), dtype=torch.float64, device=_collective_device(ctx))
    dist.broadcast(tensor, src=0)
    return tuple(float(v) for v in tensor.cpu().tolist())


def all_true(flag: bool, ctx: Context) -> bool:
    """Whether `flag` holds on every rank (so that all ranks skip a step together, or none does)."""
    if not ctx.active:
        return flag
    tensor = torch.tensor([1 if flag else 0], dtype=torch.int32, device=_collective_device(ctx))
    dist.all_reduce(tensor, op=dist.ReduceOp.MIN)
    return bool(tensor.item())


def barrier(ctx: Context) -> None:
    """Wait for every rank (no-op with one process)."""
    if ctx.active:
        dist.barrier(device_ids=[ctx.device.index] if ctx.device.type == "cuda" else None)


def _collective_device(ctx: Context) -> torch.device:
    """NCCL reduces only CUDA tensors; gloo takes CPU ones."""
    return ctx.device if dist.get_backend() == "nccl" else torch.device("cpu")
