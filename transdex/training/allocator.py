"""glibc's malloc told to keep the memory a training step frees, for the next step to reuse.

glibc serves every allocation above its mmap threshold (which grows with use but never past 32 MB) with a fresh
``mmap`` and unmaps it on free. A `cpu` policy step's activations are larger than that (the global cloud's
(64, 1024, 256) float features are 67 MB), so every step the kernel faulted in and zeroed them again page by
page: the element-wise layers (LayerNorm, ReLU and their backward) ran at a few GB/s. With mmap turned off and
the heap's top kept, the same pages serve every step: the `cpu` TransDex step 1.7x (one thread) to 2.0x (two
threads) the samples/s, the same bits (docs/training.md, "The allocator"). Only glibc has ``mallopt``; elsewhere
(macOS, musl) this does nothing.
"""

from __future__ import annotations

import ctypes
import logging
import sys

logger = logging.getLogger(__name__)

M_TRIM_THRESHOLD = -1  # glibc's malloc.h
M_MMAP_MAX = -4
NEVER = -1  # as M_TRIM_THRESHOLD: the heap's free top is never returned (glibc returns all of it once over)


def keep_freed_memory() -> bool:
    """Serve large allocations from the heap and keep freed memory (glibc); True when glibc took the settings.

    Process-wide and not undone: the process keeps its peak memory until it exits, which a training run does
    anyway from its first step on.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library the process runs on
    except (OSError, AttributeError):
        return False
    kept = mallopt(M_MMAP_MAX, 0) == 1 and mallopt(M_TRIM_THRESHOLD, NEVER) == 1
    logger.debug("malloc keeps freed memory: %s", kept)
    return kept
