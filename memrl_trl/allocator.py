"""Keep freed memory in the process for reuse: a glibc ``malloc`` setting that a run applies when it starts.

Every meta-iteration allocates and frees the same large tensors: a [B, D, H] batch, the estimator's activations
over all B·D·H states and their gradients (10 MB each at 2-D navigation's 20 × 20 × 100 with 64 hidden units).
glibc hands blocks this large to ``mmap`` and gives them back to the OS when they are freed (or trims them off the
top of its heap), so the next iteration's block of the same size is new memory again, and its first touch costs
one page fault per 4 KiB page: 17,000-27,000 faults an iteration there. :func:`keep_freed_memory` raises
``M_MMAP_THRESHOLD`` and ``M_TRIM_THRESHOLD`` (``mallopt(3)``), so such blocks come from the heap and stay there
once freed, and the next iteration reuses them without a fault. It changes where tensors live, never what they
hold: a run's numbers are the same bit for bit with or without it (a test checks this). The cost is that the
process keeps its peak heap instead of returning it between iterations (about 120 MB more resident memory on
2-D navigation's preset). ``benchmarks/before_after.py`` measures what it buys (docs/benchmarks.md).

A run applies it when its config's ``keep_freed_memory`` is true (the default), where it applies ``num_threads``
(:func:`memrl_trl.build.assemble`): importing the package sets nothing. It is the in-process counterpart of the
jemalloc or tcmalloc ``LD_PRELOAD`` that PyTorch's CPU performance guide suggests. On a C library other than glibc
(macOS, musl, Windows) it does nothing and says so in the debug log.
"""

from __future__ import annotations

import ctypes
import logging

__all__ = ["keep_freed_memory"]

log = logging.getLogger(__name__)

# mallopt(3) parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: blocks up to this size come from the heap; older glibc versions refuse values above HEAP_MAX_SIZE / 2 (32 MiB on
#: 64-bit), so the fallback is the largest value every glibc takes
_MMAP_THRESHOLDS = (1 << 30, 32 << 20)
#: free memory at the top of the heap is returned to the OS only beyond this (the largest value mallopt's int takes)
_TRIM_THRESHOLD = 2**31 - 1

_kept = False                     # set by this process already


def _glibc():
    """The process's glibc (a ``ctypes.CDLL``), or ``None`` on any other C library."""
    try:
        libc = ctypes.CDLL(None)        # the symbols the process has loaded, its C library's among them
    except (OSError, TypeError):        # TypeError: Windows has no such handle
        return None
    # gnu_get_libc_version is glibc's own; musl has a mallopt that does nothing
    return libc if hasattr(libc, "gnu_get_libc_version") and hasattr(libc, "mallopt") else None


def keep_freed_memory() -> bool:
    """Let glibc keep freed blocks for reuse instead of unmapping or trimming them (see the module docstring).

    Returns ``True`` when the setting is in force (set now or by an earlier call), ``False`` where the C library is
    not glibc or refuses it; the process is unchanged then. Process-wide and not undone: call it once, at the
    start of a run, as the trainer does.
    """
    global _kept
    if _kept:
        return True
    libc = _glibc()
    if libc is None:
        log.debug("keep_freed_memory: the C library is not glibc; malloc is left as it is")
        return False
    for threshold in _MMAP_THRESHOLDS:
        if libc.mallopt(_M_MMAP_THRESHOLD, threshold) == 1:
            break
    else:
        log.warning("keep_freed_memory: glibc refused M_MMAP_THRESHOLD; malloc is left as it is "
                    "(set keep_freed_memory=false to silence this)")
        return False
    if libc.mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD) != 1:
        log.warning("keep_freed_memory: glibc refused M_TRIM_THRESHOLD; freed blocks below %d MiB are reused, "
                    "the top of the heap may still be trimmed", threshold >> 20)
    _kept = True
    log.debug("keep_freed_memory: glibc keeps freed blocks up to %d MiB for reuse", threshold >> 20)
    return True
