"""
Keep freed memory in the process, so that the large tensors of a gradient update do not page-fault at every update.

A DualSMC update allocates and frees the same few-MB tensors (the discriminator's batch of B × (1 + 2 × negatives)
rows, their gradients) at every step. glibc's malloc serves blocks above its mmap threshold with fresh ``mmap`` pages
and returns freed memory at the top of the heap to the system once it exceeds its trim threshold; both make the next
update touch new pages: about 3,000 page faults per update at the paper's floor sizes (one env: update 38.5 → 27.8 ms
without them; docs/results.md, "Speed"). Raising both thresholds keeps the freed pages mapped for reuse, which is what
jemalloc or tcmalloc (the allocators PyTorch's CPU performance guide recommends through ``LD_PRELOAD``) do by
default. The cost: the process's resident memory stays at its high-water mark instead of shrinking after a peak.

This changes a setting of the whole process (every library's allocations, from then on), so DualSMC applies it only
in ``learn`` and only with ``tune_allocator`` on (see :class:`sb3_dualsmc.DualSMC`).
"""

import ctypes
import functools
import platform

# mallopt(3) parameters (malloc.h)
M_TRIM_THRESHOLD = -1
M_TOP_PAD = -2
M_MMAP_THRESHOLD = -3

#: The largest mmap threshold glibc accepts on 64-bit systems (``DEFAULT_MMAP_THRESHOLD_MAX``): 32 MiB.
MAX_MMAP_THRESHOLD = 32 * 2**20

_applied: tuple[int, int, int] | None = None


@functools.cache
def glibc_available() -> bool:
    """Whether this process runs on glibc (Linux), whose ``mallopt`` :func:`retain_freed_memory` calls (cached:
    ``platform.libc_ver`` reads the interpreter's binary)."""
    return platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"


def retain_freed_memory(
    mmap_threshold: int = MAX_MMAP_THRESHOLD, trim_threshold: int = 2**30, top_pad: int = 64 * 2**20
) -> bool:
    """
    Make glibc's malloc keep freed memory for reuse (``mallopt``): blocks below ``mmap_threshold`` come from the heap
    instead of fresh ``mmap`` pages, and the heap is not shrunk until ``trim_threshold`` bytes at its top are free.

    :param mmap_threshold: bytes; blocks at least this large are still mapped directly (at most 32 MiB, glibc's limit)
    :param trim_threshold: bytes of free memory at the top of the heap that glibc keeps before returning it
    :param top_pad: bytes added to every extension of the heap
    :return: True when the settings are in effect (now or from an earlier call with the same values); False where the
        C library is not glibc (nothing is changed)
    """
    global _applied
    if not 0 < mmap_threshold <= MAX_MMAP_THRESHOLD:
        raise ValueError(f"mmap_threshold must lie in (0, {MAX_MMAP_THRESHOLD}] bytes (glibc's limit), got {mmap_threshold}")
    if trim_threshold <= 0 or top_pad < 0:
        raise ValueError(f"trim_threshold must be > 0 and top_pad >= 0 bytes, got {trim_threshold} and {top_pad}")
    settings = (mmap_threshold, trim_threshold, top_pad)
    if _applied == settings:
        return True
    if not glibc_available():
        return False
    libc = ctypes.CDLL("libc.so.6")
    for parameter, value in zip((M_MMAP_THRESHOLD, M_TRIM_THRESHOLD, M_TOP_PAD), settings, strict=True):
        if libc.mallopt(parameter, ctypes.c_int(value)) != 1:
            raise RuntimeError(f"glibc's mallopt({parameter}, {value}) failed")
    _applied = settings
    return True
