"""Hand freed heap memory back to the operating system (glibc), so that a long streaming pass stays flat.

A streaming pass allocates and frees the same few megabyte-sized temporaries per batch, while a handful of
small results (one per batch) live on. glibc's dynamic mmap threshold soon serves those temporaries from the
heap, and the long-lived small blocks between the freed ones keep the heap from shrinking: without a trim the
motion pass's resident memory grows with the video's length. ``malloc_trim(0)`` every few dozen frames returns
the free pages, whatever their place in the heap.
"""

import ctypes
import ctypes.util
from typing import Optional

_libc: Optional[ctypes.CDLL] = None
_checked = False


def _glibc() -> Optional[ctypes.CDLL]:
    global _libc, _checked
    if not _checked:
        _checked = True
        name = ctypes.util.find_library("c")
        try:
            libc = ctypes.CDLL(name) if name else None
            _libc = libc if libc is not None and hasattr(libc, "malloc_trim") else None
        except OSError:
            _libc = None
    return _libc


def release_free_memory() -> bool:
    """Return the heap's free pages to the operating system.

    Returns:
        True where glibc's ``malloc_trim`` was called (Linux); False elsewhere (a no-op: macOS and Windows
        allocators return memory on their own terms).
    """
    libc = _glibc()
    if libc is None:
        return False
    libc.malloc_trim(0)
    return True
