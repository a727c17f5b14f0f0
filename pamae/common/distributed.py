"""Data-parallel training under torchrun (torch.distributed + DistributedDataParallel).

`torchrun --nproc-per-node N -m pamae train ...` starts N copies of the same run. Every copy
builds the same global batch order and noise (they are functions of the seed and the step)
and trains on its 1/N slice of each batch; DDP averages the gradients, so N processes take
the step one process takes on the whole batch, up to the order of float sums and PAMAE's
load-balancing term, a function of the batch-mean routing (docs/gpu.md). Rank 0 alone writes logs,
validation and checkpoints. Without torchrun (WORLD_SIZE unset) nothing here is used.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class World:
    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @property
    def distributed(self) -> bool:
        return self.size > 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    def rows(self, batch_size: int) -> slice:
        """This process's slice of a global batch of `batch_size` rows."""
        if batch_size % self.size:
            raise ValueError(
                f"batch_size {batch_size} is not divisible by the {self.size} torchrun processes"
            )
        share = batch_size // self.size
        return slice(self.rank * share, (self.rank + 1) * share)

    def barrier(self) -> None:
        if self.distributed:
            dist.barrier()

    @contextlib.contextmanager
    def main_first(self):
        """Rank 0 runs the block first (e.g. writes a cache file); the others then run it (and
        read what rank 0 wrote)."""
        if not self.main:
            self.barrier()
        yield
        if self.main:
            self.barrier()

    def share(self, count: torch.Tensor) -> torch.Tensor:
        """size * count / (sum of count over the processes): the weight that turns the mean of
        the processes' per-slice means into the mean over the whole batch."""
        total = count.detach().clone()
        dist.all_reduce(total)
        return self.size * count.detach() / total

    def mean(self, values: torch.Tensor) -> torch.Tensor:
        """The mean of `values` over the processes (for logging)."""
        if not self.distributed:
            return values
        values = values.detach().clone()
        dist.all_reduce(values)
        return values / self.size


def init_world(device: torch.device) -> World:
    """The process group torchrun describes in the environment (gloo on CPU, nccl on CUDA)."""
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size == 1:
        return World()
    rank, local_rank = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    if device.type == "cuda":
        torch.cuda.set_device(local_rank)
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return World(rank, size, local_rank)


def shutdown(world: World) -> None:
    if world.distributed and dist.is_initialized():
        dist.destroy_process_group()
