"""Training on several processes with PyTorch's own engine: ``torch.distributed`` and
``DistributedDataParallel`` (DDP), started by ``torchrun``::

    torchrun --nproc_per_node 2 -m purposer_lite.train vq --data data/tiny

How the trainers use it (``train_vq``, ``train_gpt``, ``train_targets``):

- **one global batch, cut into shards.** Every rank draws the same global batch of ``batch_size`` clips
  (the same seeded generator: this is our distributed sampler) and the same random extras for it
  (corrupted steps, target steps, VAE noise), then keeps its own ``batch_size / world`` rows. DDP
  averages the gradients, so a step on N processes is the step one process takes on the whole batch:
  same training config, same weights up to float rounding, same cache key;
- **rank 0 alone** writes checkpoints and shows progress bars; the others wait for it at a barrier;
- the quantizer's dead-code reset averages the code usage and gathers the encoder outputs of all
  ranks first, so every rank moves the same codes to the same places;
- backend: ``gloo`` on CPU, ``nccl`` on CUDA (one GPU per process, ``cuda:LOCAL_RANK``).

Without ``torchrun`` (no ``WORLD_SIZE`` in the environment) everything runs as one process of world 1.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, fields

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class World:
    """Where this process stands: ``rank`` of ``size`` processes."""

    rank: int = 0
    size: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.size > 1

    def shard(self, x):
        """This rank's rows of a global batch ``x`` (a tensor, or anything with ``.index(slice)``)."""
        if not self.active:
            return x
        n = len(x) if isinstance(x, torch.Tensor) else next(
            len(getattr(x, f.name)) for f in fields(x) if getattr(x, f.name) is not None)
        if n % self.size:
            raise ValueError(f"a global batch of {n} does not split evenly over {self.size} processes; "
                             f"choose a batch size divisible by {self.size}")
        per = n // self.size
        rows = slice(self.rank * per, (self.rank + 1) * per)
        return x[rows] if isinstance(x, torch.Tensor) else x.index(rows)

    def wrap(self, module: torch.nn.Module, device) -> torch.nn.Module:
        """``module`` in DDP when there are several processes (buffers are not broadcast: the trainers
        keep them equal themselves)."""
        if not self.active:
            return module
        from torch.nn.parallel import DistributedDataParallel as DDP

        device = torch.device(device)
        ids = [device.index] if device.type == "cuda" else None
        # static_graph: the same parameters take part in every step (DDP then copes with ones that never do)
        kw = dict(device_ids=ids, static_graph=True)
        try:                        # torch >= 2.12 names it forward_sync_buffers (buffers still synced at init)
            return DDP(module, forward_sync_buffers=False, **kw)
        except TypeError:
            return DDP(module, broadcast_buffers=False, **kw)

    def barrier(self):
        if self.active:
            dist.barrier()

    def mean_(self, t: torch.Tensor) -> torch.Tensor:
        """Average ``t`` over the ranks, in place."""
        if self.active:
            dist.all_reduce(t, op=dist.ReduceOp.SUM)
            t.div_(self.size)
        return t

    def gather(self, t: torch.Tensor) -> torch.Tensor:
        """Every rank's ``t`` (same shape on all), concatenated along dim 0 in rank order."""
        if not self.active:
            return t
        parts = [torch.empty_like(t) for _ in range(self.size)]
        dist.all_gather(parts, t.contiguous())
        return torch.cat(parts)

    def max_param_gap(self, module: torch.nn.Module) -> float:
        """Largest difference between this rank's parameters and rank 0's (0 in one process)."""
        if not self.active:
            return 0.0
        flat = torch.cat([p.detach().flatten() for p in module.parameters()])
        ref = flat.clone()
        dist.broadcast(ref, 0)
        gap = (flat - ref).abs().max()
        dist.all_reduce(gap, op=dist.ReduceOp.MAX)
        return float(gap)


_WORLD = World()


def world() -> World:
    """The world this process trains in (world 1 unless :func:`setup` joined a torchrun group)."""
    return _WORLD


def setup(device=None) -> tuple[World, torch.device]:
    """Join the process group torchrun started (if any) and pick this process's device:
    ``device`` if given, else ``cuda:LOCAL_RANK`` when CUDA is there, else the CPU."""
    global _WORLD
    size = int(os.environ.get("WORLD_SIZE", "1"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if device is None:
        device = torch.device(f"cuda:{local}") if torch.cuda.is_available() else torch.device("cpu")
    device = torch.device(device)
    if device.type == "cuda" and device.index is None:
        device = torch.device("cuda", local)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if size > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    if dist.is_initialized():
        _WORLD = World(dist.get_rank(), dist.get_world_size())
    return _WORLD, device


def teardown(clean: bool = True):
    """Leave the process group. After a run that ended well (``clean``), first drop what still holds the group
    (a DDP wrapper waiting for the garbage collector) and wait at a barrier, so that no rank closes its
    connections while another is still finishing the last collective: gloo can abort a process at exit
    ("terminate called without an active exception") when its group outlives ``destroy_process_group`` or a
    peer's sockets close under it. After an error the barrier is skipped, since the other ranks may never come."""
    global _WORLD
    if dist.is_initialized():
        if clean:
            import gc
            gc.collect()
            dist.barrier()
        dist.destroy_process_group()
    _WORLD = World()
