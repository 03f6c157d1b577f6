"""Process-wide settings of the command line: what the ``stn-stab`` process, which owns its process, sets before it
imports numpy, OpenCV or torch. The library sets none of these; an application that embeds it keeps its own.

Both were measured on ``stn-stab stabilize`` of a 10 s 720p clip on a 2-core VM (docs/benchmarks.md):

- **One OpenBLAS thread.** numpy starts OpenBLAS's thread pool when it is imported. The command line does no
  sizeable linear algebra in numpy (the path filters run on a few hundred samples; torch has its own threads),
  and starting the pool cost 0.15-0.25 CPU-seconds, on the core that the decoder wants. It also means that no BLAS
  thread is alive when the decoder process is forked (Python 3.12 warns about forking a threaded process).
- **No transparent huge pages.** x264 asks for huge pages for its frame buffers (``madvise``), and numpy for
  arrays of 4 MB and more. Zeroing a 2 MB page on its first touch was slow on the VM (0.4-0.5 CPU-seconds of
  kernel time as the render pass started, with a core idle meanwhile); with 4 KB pages that cost goes. 8
  interleaved pairs: 7.32 against 7.90 s (median), 7 pairs of 8 faster. The setting is inherited by every child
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
