"""keep_freed_memory: a large tensor comes from glibc's heap and its memory stays there for the
next one, instead of a fresh mmap given back when freed. Read off glibc's own counters
(``mallinfo2``), each time in a process of its own, since the setting is process-wide."""

import platform
import subprocess
import sys

import pytest

PROBE = """
import ctypes, sys, torch
from c2f.engine.devices import keep_freed_memory
class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in ("arena", "ordblks", "smblks", "hblks", "hblkhd",
                                                      "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL(None)
libc.mallinfo2.restype = MallInfo2
took = keep_freed_memory() if sys.argv[1] == "keep" else None
before = libc.mallinfo2().hblkhd
tensor = torch.empty(30 * 1024 * 1024 // 4)  # 30 MiB: above any threshold glibc adapted to, below 32 MiB
mapped = libc.mallinfo2().hblkhd - before
del tensor
print(took, mapped, libc.mallinfo2().fordblks)
"""
MIB = 1 << 20


def probe(mode: str) -> tuple[str, int, int]:
    result = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True)
    took, mapped, heap_free = result.stdout.split()
    return took, int(mapped), int(heap_free)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="a glibc setting")
def test_a_freed_tensors_memory_stays_in_the_heap_for_the_next_one():
    took, mapped, heap_free = probe("keep")
    assert took == "True"
    assert mapped == 0 and heap_free >= 30 * MIB
    # the test of the test: by default the same tensor is a mapping of its own, unmapped when freed
    _, mapped, heap_free = probe("default")
    assert mapped >= 30 * MIB and heap_free < 30 * MIB
