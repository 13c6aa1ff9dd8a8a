"""keep_freed_memory: a training-sized tensor comes from the heap, not from a fresh mmap, once it has run."""

import ctypes
import subprocess
import sys

import pytest

# In a child process: the setting is process-wide and cannot be undone.
SCRIPT = """
import ctypes, torch
from transdex.training.allocator import keep_freed_memory

class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]

libc = ctypes.CDLL(None)
libc.mallinfo2.restype = MallInfo2

def mapped_bytes_while_holding_64_mb():
    held = torch.empty(64 << 20, dtype=torch.uint8)
    return libc.mallinfo2().hblkhd

before = mapped_bytes_while_holding_64_mb()
kept = keep_freed_memory()
print(before, kept, mapped_bytes_while_holding_64_mb())
"""


def _glibc_with_mallinfo2() -> bool:
    try:
        return sys.platform.startswith("linux") and hasattr(ctypes.CDLL(None), "mallinfo2")
    except OSError:
        return False


@pytest.mark.skipif(not _glibc_with_mallinfo2(), reason="glibc's malloc (2.33 or later) only")
def test_a_large_tensor_is_served_from_the_heap_once_freed_memory_is_kept():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True).stdout
    before, kept, after = out.split()
    assert int(before) >= 64 << 20  # glibc's default: a fresh mapping for it
    assert kept == "True"
    assert int(after) < 64 << 20
