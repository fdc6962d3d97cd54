"""Processes and random state of a training run: torchrun's environment, the process group, the
collectives the engine needs beside DDP's, seeding, and the RNG states a checkpoint saves so
that a resumed run draws what it would have.

Every collective here is called by every process at the same point of the run; with one process
each is the identity, so single-process code never needs a process group.
"""

from __future__ import annotations

import contextlib
import datetime
import os
import random

import numpy as np
import torch
import torch.distributed as dist

from c2f.errors import C2FError


def distributed() -> tuple[int, int, int]:
    """(rank, world size, local rank) from torchrun's environment; (0, 1, 0) otherwise."""
    return (int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("LOCAL_RANK", 0)))


def init_distributed(world_size: int, local_rank: int, timeout_s: float = 1800) -> torch.device:
    """This process's device; under torchrun also the process group (NCCL on CUDA, else gloo),
    whose ``timeout_s`` bounds how long a process waits for the others in one collective."""
    if torch.cuda.is_available():
        device = torch.device("cuda", local_rank)
        torch.cuda.set_device(device)
        backend = "nccl"
    else:
        device = torch.device("cpu")
        backend = "gloo"
    if world_size > 1 and not dist.is_initialized():
        dist.init_process_group(backend=backend, timeout=datetime.timedelta(seconds=timeout_s))
    return device


def finish_distributed() -> None:
    """Leave the process group (every process at the end of a run), so NCCL frees its resources
    and the job exits without the "process group was not destroyed" warning."""
    if dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()


def _world() -> int:
    return dist.get_world_size() if dist.is_initialized() else 1


def broadcast_from_rank0(value, device: torch.device):
    """Rank 0's ``value`` on every process (a picklable object: rank 0 reads a file, the others
    need not see it). Rank 0 may pass an exception: every process raises it."""
    if _world() > 1:
        box = [value]
        dist.broadcast_object_list(box, src=0, device=device if device.type == "cuda" else None)
        value = box[0]
    if isinstance(value, BaseException):
        raise value
    return value


def raise_if_any_failed(error: BaseException | None, device: torch.device, where: str) -> None:
    """Every process calls this with its own exception (or None): if any process failed, every
    process raises, the failed ones their own error, the others one that names the failed process.

    Without it an error on one process (a corrupt image, say) leaves the others waiting for it
    inside the next gradient all-reduce until the process group's timeout.
    """
    if _world() == 1:
        if error is not None:
            raise error
        return
    failed = torch.tensor([0.0 if error is None else 1.0], device=device)
    dist.all_reduce(failed, op=dist.ReduceOp.MAX)
    if failed.item() == 0:
        return
    messages = [None] * _world()
    dist.all_gather_object(messages, None if error is None else f"{type(error).__name__}: {error}")
    if error is not None:
        raise error
    culprits = [(rank, text) for rank, text in enumerate(messages) if text is not None]
    rank, text = culprits[0]
    raise C2FError(f"process {rank} of {_world()} failed {where}, so this process stops too: {text}")


def all_reduce_mean(values: torch.Tensor) -> torch.Tensor:
    """The mean over processes of a tensor every process holds (itself with one process)."""
    if _world() == 1:
        return values
    values = values.clone()
    dist.all_reduce(values, op=dist.ReduceOp.SUM)
    return values / _world()


def all_gather_objects(value) -> list:
    """Every process's ``value``, in rank order (``[value]`` with one process)."""
    if _world() == 1:
        return [value]
    gathered = [None] * _world()
    dist.all_gather_object(gathered, value)
    return gathered


@contextlib.contextmanager
def restored_global_flags():
    """Run a block, then put back the process-wide switches a training run may turn: deterministic
    algorithms, cuDNN's benchmark mode, TF32 on CUDA and ``CUBLAS_WORKSPACE_CONFIG``, so that a
    notebook kernel or a test session goes on as it was before :func:`c2f.train.train`."""
    saved = (
        torch.are_deterministic_algorithms_enabled(),
        torch.is_deterministic_algorithms_warn_only_enabled(),
        torch.backends.cudnn.benchmark,
        torch.backends.cuda.matmul.allow_tf32,
        torch.backends.cudnn.allow_tf32,
        os.environ.get("CUBLAS_WORKSPACE_CONFIG"),
    )
    try:
        yield
    finally:
        deterministic, warn_only, benchmark, matmul_tf32, cudnn_tf32, workspace = saved
        torch.use_deterministic_algorithms(deterministic, warn_only=warn_only)
        torch.backends.cudnn.benchmark = benchmark
        torch.backends.cuda.matmul.allow_tf32 = matmul_tf32
        torch.backends.cudnn.allow_tf32 = cudnn_tf32
        if workspace is None:
            os.environ.pop("CUBLAS_WORKSPACE_CONFIG", None)
        else:
            os.environ["CUBLAS_WORKSPACE_CONFIG"] = workspace


def seed_everything(seed: int, deterministic: bool) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)
    if deterministic:
        torch.use_deterministic_algorithms(True, warn_only=False)
        torch.backends.cudnn.benchmark = False
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")


def seed_process(seed: int, rank: int, world_size: int) -> None:
    """After every process has built the same model from ``seed``: under torchrun each process
    draws its own dropout masks from ``seed + rank``. (One process keeps the stream it started
    with, so single-process runs draw as they always did.)"""
    if world_size > 1:
        random.seed(seed + rank)
        np.random.seed((seed + rank) % (2**32))
        torch.manual_seed(seed + rank)


def rng_state(device: torch.device | None = None) -> dict:
    """This process's RNG states: torch's CPU generator, numpy's, Python's, and the CUDA
    generator of this process's own device (not every visible one)."""
    state = {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state()[1].tolist(),
        "python": list(random.getstate()[1]),
    }
    if device is not None and device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def set_rng_state(state: dict, device: torch.device | None = None) -> None:
    torch.set_rng_state(state["torch"])
    cuda = state.get("cuda")
    if cuda is not None and device is not None and device.type == "cuda":
        if isinstance(cuda, list):  # older checkpoints saved every visible device's state
            cuda = cuda[device.index or 0] if len(cuda) > (device.index or 0) else None
        if cuda is not None:
            torch.cuda.set_rng_state(cuda, device)
