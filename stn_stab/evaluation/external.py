"""The external stabilisers the evaluation compares against: FFmpeg's vid.stab (two passes) and deshake.

Both run with their default settings in their own ``ffmpeg`` processes, timed like our systems, and encode
like every output of the evaluation (:data:`ENCODE_ARGS`: libx264, preset veryfast, CRF 18, yuv420p, no
audio). The ``ffmpeg`` is the one bundled with ``imageio-ffmpeg`` when that package is importable, else the
first one on ``PATH``; a peer whose filter that build lacks is skipped with a reason.
"""

import os
import shutil
import subprocess
from functools import lru_cache
from typing import Dict, List, Optional, Tuple

from stn_stab.evaluation.process import ProcessStats, run_measured

__all__ = ["ENCODE_ARGS", "ENCODE_DESCRIPTION", "PEERS", "PEER_FILTERS", "ffmpeg_command", "ffmpeg_filters",
           "ffmpeg_version", "find_ffmpeg", "peer_availability", "peer_commands", "run_peer"]

#: the encoding of every evaluated output (our CLI's writer uses the same: libx264 veryfast, --crf 18)
ENCODE_ARGS: Tuple[str, ...] = ("-c:v", "libx264", "-preset", "veryfast", "-crf", "18", "-pix_fmt", "yuv420p",
                                "-an")
#: the same in words, for reports
ENCODE_DESCRIPTION = "libx264, preset veryfast, CRF 18, yuv420p"
#: peer name -> one-line description
PEERS: Dict[str, str] = {
    "vid.stab": "FFmpeg vid.stab, defaults: vidstabdetect then vidstabtransform (two passes)",
    "deshake": "FFmpeg deshake filter, defaults (one pass)",
}
#: the FFmpeg filters each peer needs
PEER_FILTERS: Dict[str, Tuple[str, ...]] = {"vid.stab": ("vidstabdetect", "vidstabtransform"),
                                            "deshake": ("deshake",)}


def find_ffmpeg() -> Optional[str]:
    """Path of the ``ffmpeg`` to use: imageio-ffmpeg's bundled binary, else ``ffmpeg`` on ``PATH``, else None."""
    try:
        import imageio_ffmpeg

        exe = imageio_ffmpeg.get_ffmpeg_exe()
        if exe and os.path.isfile(exe):
            return exe
    except (ImportError, RuntimeError):  # not installed, or its binary is missing
        pass
    return shutil.which("ffmpeg")


@lru_cache(maxsize=8)
def ffmpeg_filters(ffmpeg: str) -> frozenset:
    """Names of the filters ``ffmpeg`` was built with (``ffmpeg -filters``); empty if it cannot run."""
    try:
        proc = subprocess.run([ffmpeg, "-hide_banner", "-filters"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return frozenset()
    names = set()
    for line in proc.stdout.splitlines():
        parts = line.split()
        # " TSC vidstabdetect  V->V  description": flags, name, in->out
        if len(parts) >= 3 and "->" in parts[2]:
            names.add(parts[1])
    return frozenset(names)


@lru_cache(maxsize=8)
def ffmpeg_version(ffmpeg: str) -> str:
    """First line of ``ffmpeg -version`` without the copyright (e.g. ``ffmpeg version 7.0.2-static``)."""
    try:
        out = subprocess.run([ffmpeg, "-version"], capture_output=True, text=True, timeout=60).stdout
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.split("\n")[0].split(" Copyright")[0].strip() or "unknown"


def peer_availability(ffmpeg: Optional[str]) -> Dict[str, Optional[str]]:
    """For each of :data:`PEERS`: None when it can run, else why not (one line)."""
    if ffmpeg is None:
        return {name: "no ffmpeg found (pip install imageio-ffmpeg, or put ffmpeg on PATH)" for name in PEERS}
    filters = ffmpeg_filters(ffmpeg)
    if not filters:
        return {name: f"{ffmpeg} -filters failed" for name in PEERS}
    reasons: Dict[str, Optional[str]] = {}
    for name, needed in PEER_FILTERS.items():
        missing = [f for f in needed if f not in filters]
        reasons[name] = f"{ffmpeg} lacks the {', '.join(missing)} filter(s)" if missing else None
    return reasons


def ffmpeg_command(ffmpeg: str, inp: str, out: Optional[str], video_filter: str, threads: int) -> List[str]:
    """An ``ffmpeg`` command applying ``video_filter`` to ``inp``; ``out=None`` decodes to nothing (an analysis
    pass), else encodes with :data:`ENCODE_ARGS`. ``threads`` bounds decoding, filtering and encoding."""
    tail = ["-f", "null", "-"] if out is None else [*ENCODE_ARGS, out]
    return [ffmpeg, "-hide_banner", "-loglevel", "error", "-nostdin", "-y", "-threads", str(threads), "-i", inp,
            "-filter_threads", str(threads), "-vf", video_filter, "-threads", str(threads), *tail]


VIDSTAB_TRANSFORMS = "vidstab.trf"  # relative to the working folder: no path escaping in the filter graph


def peer_commands(name: str, ffmpeg: str, inp: str, out: str, threads: int = 1) -> List[List[str]]:
    """The ``ffmpeg`` command(s) of a peer, run in order in one working folder (vid.stab: detect, transform).

    Raises:
        ValueError: unknown peer.
    """
    if name == "deshake":
        return [ffmpeg_command(ffmpeg, inp, out, "deshake", threads)]
    if name == "vid.stab":
        return [ffmpeg_command(ffmpeg, inp, None, f"vidstabdetect=result={VIDSTAB_TRANSFORMS}", threads),
                ffmpeg_command(ffmpeg, inp, out, f"vidstabtransform=input={VIDSTAB_TRANSFORMS}", threads)]
    raise ValueError(f"unknown peer {name!r}; choose one of {', '.join(PEERS)}")


def run_peer(name: str, ffmpeg: str, inp: str, out: str, workdir: str, threads: int = 1) -> ProcessStats:
    """Stabilise ``inp`` into ``out`` with a peer; wall time and peak RSS over all its passes.

    Args:
        name: one of :data:`PEERS`.
        ffmpeg: the ffmpeg binary (:func:`find_ffmpeg`).
        inp: input video.
        out: output video (``.mp4``), replaced if present.
        workdir: an existing folder for the vid.stab transforms file (deleted afterwards); one run at a time.
        threads: threads for FFmpeg's decoder, filters and encoder.

    Raises:
        ValueError: unknown peer.
    """
    commands = peer_commands(name, ffmpeg, os.path.abspath(inp), os.path.abspath(out), threads)
    wall, peak = 0.0, 0.0
    stats = ProcessStats(0.0, 0.0, 0, "")
    try:
        for command in commands:
            stats = run_measured(command, cwd=workdir)
            wall, peak = wall + stats.wall_s, max(peak, stats.peak_rss_mb)
            if stats.returncode != 0:
                break
    finally:
        transforms = os.path.join(workdir, VIDSTAB_TRANSFORMS)
        if os.path.exists(transforms):
            os.remove(transforms)
    return ProcessStats(wall, peak, stats.returncode, stats.stderr)
