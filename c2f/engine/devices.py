"""Devices: which one a model runs on, waiting for it before a clock is read, and whether it
computes bfloat16 natively.

:func:`resolve_device` turns ``auto`` / ``cpu`` / ``cuda`` / ``cuda:N`` into a ``torch.device``
(``auto``: CUDA when ``torch.cuda.is_available()``, else the CPU), and a device this machine does
not have into a one-line error. :func:`synchronize` waits for a CUDA device's queued work, so
that a clock read after it measures the computation, not its launch. :func:`keep_freed_memory`
stops glibc from handing a CPU training step's large tensors back to the kernel between steps.
"""

from __future__ import annotations

import ctypes
import platform
from pathlib import Path

import torch

from c2f.errors import C2FError

DEVICES = "auto, cpu, cuda or cuda:N"
# glibc's mallopt parameters (malloc.h) and the largest mmap threshold it accepts on 64 bits
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
LARGEST_MMAP_THRESHOLD = 32 * 1024 * 1024
TRIM_THRESHOLD = 1 << 30


def keep_freed_memory() -> bool:
    """Let this process reuse the memory of freed tensors instead of returning it to the kernel;
    True where it took effect (Linux with glibc), else False and nothing changed.

    By default glibc serves an allocation above its mmap threshold (which it adapts, up to 32
    MiB) with a mapping of its own and unmaps it when it is freed, and it trims the heap's free top
    back to the kernel; a training step's activations (the tiny step: a dozen maps of 1-15 MB)
    then keep arriving as fresh pages the kernel must fault in and zero: measured on a 2-core VM,
    4,000-6,000 minor page faults and 11-15 ms of system time a step. A fixed threshold of 32 MiB
    and a trim threshold of 1 GiB keep freed blocks in the heap for the next step: 70-200 faults,
    the step 120 instead of 131 ms (three alternating runs; README, "Speed"). The cost: the
    process keeps its peak memory until it exits. A process-wide setting; training calls it on
    the CPU, once per run. ``tests/test_freed_memory.py`` reads the effect off ``mallinfo2``.
    """
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    libc = ctypes.CDLL(None)
    mapped = libc.mallopt(M_MMAP_THRESHOLD, LARGEST_MMAP_THRESHOLD)
    return bool(mapped and libc.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))


def resolve_device(device="auto") -> torch.device:
    """``device`` (a name or a ``torch.device``; ``auto`` or None: CUDA when available, else the
    CPU) as a ``torch.device``; a bad name or a device this machine lacks is a C2FError.

    ``cuda`` gets the current CUDA device's index, so that reports name the GPU that ran."""
    if device is None or device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(device)
    except (RuntimeError, TypeError):
        raise C2FError(f"unknown device '{device}': choose {DEVICES}") from None
    if device.type == "cpu":
        return torch.device("cpu")
    if device.type != "cuda":
        raise C2FError(f"device '{device}' is not supported: choose {DEVICES}")
    if not torch.cuda.is_available():
        raise C2FError(f"device '{device}': CUDA is not available on this machine; use --device cpu (or auto)")
    index = torch.cuda.current_device() if device.index is None else device.index
    if index >= torch.cuda.device_count():
        raise C2FError(f"device '{device}': this machine has {torch.cuda.device_count()} CUDA device(s)")
    return torch.device("cuda", index)


def synchronize(device) -> None:
    """Wait until ``device`` has finished its queued work (CUDA runs asynchronously; the CPU
    needs no wait): call it before reading a clock that times GPU work."""
    device = torch.device(device)
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def bf16_supported(device="cpu") -> bool:
    """Whether ``device`` has native bfloat16 matrix arithmetic (so bf16 autocast can pay off).

    On a CPU that means AVX512-BF16 or AMX-BF16 instructions: without them oneDNN emulates bf16
    through fp32 and autocast only adds conversions. On CUDA, ``torch.cuda.is_bf16_supported``.
    """
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type != "cpu":
        return False
    capability = torch.backends.cpu.get_cpu_capability()
    if "AMX" in capability.upper():
        return True
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags
