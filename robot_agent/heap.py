"""Giving freed heap memory back to the system after a long tick."""

from __future__ import annotations

from collections.abc import Callable


def heap_trimmer() -> Callable[[], object]:
    """glibc's `malloc_trim(0)`, or a no-op elsewhere. An agent's merges and shares free
    megabytes of numpy temporaries that glibc keeps inside its heap (the threshold for
    giving large blocks back grows as they are freed); trimming after such a tick returns
    them to the system."""
    import ctypes

    try:  # the symbols already loaded (libc's among them): no library search, no ldconfig
        trim = ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):
        return lambda: None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return lambda: trim(0)
