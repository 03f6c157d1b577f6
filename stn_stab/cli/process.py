"""Process-wide settings of the command line: what the ``stn-stab`` process, which owns its process, sets before it
imports numpy, OpenCV or torch. The library sets none of these; an application that embeds it keeps its own.

Both were measured end to end on ``stn-stab stabilize`` (docs/benchmarks.md, "Speed and memory"):

- **One OpenBLAS thread.** numpy starts OpenBLAS's thread pool when it is imported. The command line does no
  sizeable linear algebra in numpy (the path filters run on a few hundred samples; torch has its own threads),
  and starting the pool costs CPU time on the core that the decoder wants. It also means that no BLAS
  thread is alive when the decoder process is forked (Python 3.12 warns about forking a threaded process).
- **No transparent huge pages.** x264 asks for huge pages for its frame buffers (``madvise``), and numpy for
  arrays of 4 MB and more. On virtual machines that hand freed memory back to their host, zeroing a huge page on
  its first touch is slow (kernel time as the render pass starts, with a core idle meanwhile); with 4 KB pages
  that cost goes, and the command ran faster in interleaved pairs. The setting is inherited by every child
  process, the programs that ``stn-stab evaluate`` runs as peers (ffmpeg) included.
"""

import ctypes
import os
import sys

_PR_SET_THP_DISABLE = 41  # <linux/prctl.h>


def disable_transparent_huge_pages() -> bool:
    """Ask Linux not to back this process's memory (and its children's) by transparent huge pages.

    Returns:
        True where ``prctl(PR_SET_THP_DISABLE)`` succeeded; False elsewhere (not Linux, or a kernel older than 3.15).
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        # not stn_stab.io.memory's libc loader: importing stn_stab.io would load numpy before the settings
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_THP_DISABLE, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def tune_command_line_process() -> None:
    """The settings above. Call before numpy is imported; a value the user set for ``OPENBLAS_NUM_THREADS`` wins."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    disable_transparent_huge_pages()
