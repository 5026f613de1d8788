"""Data-parallel training under ``torchrun``: the process's rank and the device it trains on."""

from __future__ import annotations

import dataclasses
import os

import torch

from sgr.utils.cli import UserError


@dataclasses.dataclass
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed(device_kind: str) -> Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    import torch.distributed as dist

    backend = "nccl" if device_kind == "cuda" else "gloo"
    dist.init_process_group(backend=backend)
    return Dist(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def barrier(d: Dist) -> None:
    if d.world > 1:
        import torch.distributed as dist

        dist.barrier()


DEVICES = "auto, cpu, cuda, cuda:N"


def resolve_device(name: str, d: Dist) -> torch.device:
    """``--device`` (one of ``DEVICES``) as a torch device; :class:`UserError` for anything else."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise UserError(f"--device {name}: CUDA is not available on this machine")
        if name == "cuda":
            return torch.device("cuda", d.local_rank)
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise UserError(f"--device {name}: not a device; choose one of {DEVICES}") from None
    if device.type not in ("cpu", "cuda"):
        raise UserError(f"--device {name}: this project runs on {DEVICES}")
    return device
