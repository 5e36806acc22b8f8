"""
Training on several processes: ``torchrun``'s environment and its process group.

``recog train`` and ``recog adapt --prior-from`` run under ``torchrun`` as DistributedDataParallel
(gloo on CPU, nccl on CUDA); one process without it. What a rank is and how it joins is here.
"""
from __future__ import annotations

import os

import torch


def rank_and_world() -> tuple[int, int]:
    """Return this process's rank and the number of ranks (torchrun's; 0 and 1 without it)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    return rank, world


def join_process_group(device: str) -> bool:
    """
    Join torchrun's process group unless this process has joined it; say whether this call did.

    A staged training joins once for all its stages: a group joined again after it was left
    reads the first group's addresses from torchrun's store and fails to connect (seen under
    load), so the caller that joined is the one that leaves.
    """
    _, world = rank_and_world()
    if world == 1:
        return False
    import torch.distributed as dist
    if dist.is_initialized():
        return False
    dist.init_process_group("nccl" if device == "cuda" else "gloo")
    if device == "cuda":
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    return True


def leave_process_group(joined: bool) -> None:
    """Wait until every rank is here (rank 0's checkpoint is written); leave if ``joined``."""
    if rank_and_world()[1] == 1:
        return
    import torch.distributed as dist
    dist.barrier()
    if joined:
        dist.destroy_process_group()
