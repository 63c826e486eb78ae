"""Keeping an agent's heap small: one malloc arena for every thread, and freed heap memory
given back to the system after a long tick."""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from typing import Any

M_ARENA_MAX = -8  # glibc's mallopt parameter
# swarms whose agents trim their heap: each agent keeps copies of dozens of peers' maps and
# merges as many in a tick, so that the peak is what a freed heap left behind
TRIM_ABOVE_ROBOTS = 32


def _libc_function(name: str, *argtypes: Any) -> Any:
    """A C function of the symbols already loaded (libc's among them: no library search,
    no ldconfig), returning an int; None where there is none."""
    try:
        fn = getattr(ctypes.CDLL(None), name)
    except (OSError, AttributeError):
        return None
    fn.argtypes, fn.restype = list(argtypes), ctypes.c_int
    return fn


def one_arena() -> bool:
    """Make every thread that has not allocated yet share the main malloc arena (glibc's
    `mallopt(M_ARENA_MAX, 1)`), before Zenoh starts its threads. Zenoh's receive threads
    copy every incoming share into a payload that the main thread frees once filed; in an
    arena of their own that memory stays with them, unused by the merges that follow, and
    adds to the agent's peak. False where there is no glibc."""
    mallopt = _libc_function("mallopt", ctypes.c_int, ctypes.c_int)
    return mallopt is not None and bool(mallopt(M_ARENA_MAX, 1))


def heap_trimmer() -> Callable[[], object]:
    """glibc's `malloc_trim(0)`, or a no-op elsewhere. An agent's merges and shares free
    megabytes of numpy temporaries that glibc keeps inside its heap (the threshold for
    giving large blocks back grows as they are freed); trimming after such a tick returns
    them to the system."""
    trim = _libc_function("malloc_trim", ctypes.c_size_t)
    if trim is None:
        return lambda: None
    return lambda: trim(0)
