"""VMAF (thesis Ch. 3.6) of a stabilised video against its ground truth, through FFmpeg's ``libvmaf`` filter.

VMAF needs an FFmpeg built with libvmaf. The executable is the one of ``imageio_ffmpeg`` when that package
is installed (its static builds include libvmaf), else ``ffmpeg`` on ``PATH``; the first of them whose
``ffmpeg -hide_banner -filters`` lists ``libvmaf`` is used. Without one, :func:`vmaf` returns ``None``:
VMAF is then *unavailable*, which must never be reported as a score of 0.
"""

import functools
import json
import os
import shutil
import subprocess
import tempfile
from typing import List, Optional, Tuple, Union

import av

PathLike = Union[str, "os.PathLike[str]"]

#: Seconds after which a ``-filters`` probe of an FFmpeg executable is given up.
_PROBE_TIMEOUT_S = 30.0


@functools.lru_cache(maxsize=16)
def _has_libvmaf(executable: str) -> bool:
    """Whether ``executable -hide_banner -filters`` lists the ``libvmaf`` filter (False if it cannot run)."""
    try:
        listing = subprocess.run([executable, "-hide_banner", "-filters"], capture_output=True, text=True,
                                 timeout=_PROBE_TIMEOUT_S, check=False)
    except (OSError, subprocess.SubprocessError):
        return False
    return listing.returncode == 0 and any(line.split()[1:2] == ["libvmaf"]
                                           for line in listing.stdout.splitlines())


def _candidates(ffmpeg: Optional[str]) -> List[str]:
    """FFmpeg executables to try, in order: the given one only, else imageio-ffmpeg's, then ``PATH``'s."""
    if ffmpeg is not None:
        return [ffmpeg]
    found: List[str] = []
    try:
        import imageio_ffmpeg

        found.append(imageio_ffmpeg.get_ffmpeg_exe())
    except (ImportError, RuntimeError):  # not installed, or installed without a binary
        pass
    on_path = shutil.which("ffmpeg")
    if on_path is not None and on_path not in found:
        found.append(on_path)
    return found


def find_vmaf_ffmpeg(ffmpeg: Optional[str] = None) -> Optional[str]:
    """The FFmpeg executable that :func:`vmaf` would run, or ``None`` when none has libvmaf.

    Args:
        ffmpeg: an FFmpeg executable to use instead of the search (imageio-ffmpeg's, then ``PATH``'s).

    Returns:
        The path of the first candidate whose filter list has ``libvmaf``, else ``None``.
    """
    for executable in _candidates(ffmpeg):
        if _has_libvmaf(executable):
            return executable
    return None


def vmaf_available(ffmpeg: Optional[str] = None) -> bool:
    """Whether VMAF can be computed: an FFmpeg with libvmaf was found (see :func:`find_vmaf_ffmpeg`)."""
    return find_vmaf_ffmpeg(ffmpeg) is not None


def _frame_size(path: PathLike) -> Tuple[int, int]:
    """``(width, height)`` of the first video stream of a file."""
    with av.open(os.fspath(path)) as container:
        if not container.streams.video:
            raise ValueError(f"{os.fspath(path)} has no video stream.")
        stream = container.streams.video[0]
        return int(stream.codec_context.width), int(stream.codec_context.height)


def _filter_graph(distorted_size: Tuple[int, int], reference_size: Tuple[int, int], log_name: str,
                  n_threads: int) -> str:
    """``-filter_complex`` graph: input 0 distorted, input 1 reference, then ``libvmaf`` writing JSON."""
    (dist_w, dist_h), (ref_w, ref_h) = distorted_size, reference_size
    # The reference is centre-cropped to the output size wherever it is larger, with the offsets of
    # stn_stab.metrics.functional.center_crop_to_match (extra odd pixel at the bottom / right). 4:4:4 first so
    # that odd offsets are exact (a 4:2:0 crop rounds them to even pixels).
    crop_w, crop_h = min(dist_w, ref_w), min(dist_h, ref_h)
    reference = (f"[1:v]setpts=PTS-STARTPTS,format=yuv444p,"
                 f"crop=w={crop_w}:h={crop_h}:x={(ref_w - crop_w) // 2}:y={(ref_h - crop_h) // 2}:exact=1[ref]")
    distorted = "[0:v]setpts=PTS-STARTPTS,format=yuv444p"
    if (dist_w, dist_h) != (crop_w, crop_h):
        # Only an output larger than the reference along some axis is left: VMAF needs equal sizes.
        distorted += f",scale=w={crop_w}:h={crop_h}:flags=bicubic"
    distorted += "[dist]"
    return f"{reference};{distorted};[dist][ref]libvmaf=log_fmt=json:log_path={log_name}:n_threads={n_threads}"


def vmaf(
    distorted_path: PathLike,
    reference_path: PathLike,
    ffmpeg: Optional[str] = None,
    n_threads: int = 1,
    timeout_s: Optional[float] = None,
) -> Optional[float]:
    """Pooled mean VMAF of a stabilised video (distorted) against its ground truth (reference).

    Frames are paired in order (both streams restart at timestamp 0). When the sizes differ the reference is
    first centre-cropped to the output size, the thesis' rule for all full-reference metrics (as
    :func:`~stn_stab.metrics.functional.center_crop_to_match` does); if the output is still larger along an
    axis, it is scaled (bicubic) to the cropped reference size. Both go through 8-bit 4:4:4 (VMAF scores the
    luma). FFmpeg's ``libvmaf`` filter with its default model (``vmaf_v0.6.1``) writes a JSON log in a
    temporary directory, from which the pooled mean over frames is read. VMAF lies in ``[0, 100]``; about
    100 for identical videos, and scores above ~96 are perceptually indistinguishable from the reference.

    Args:
        distorted_path: the stabilised video.
        reference_path: the ground-truth video.
        ffmpeg: an FFmpeg executable to use instead of the search (see :func:`find_vmaf_ffmpeg`).
        n_threads: libvmaf worker threads.
        timeout_s: seconds after which FFmpeg is stopped (``subprocess.TimeoutExpired``), ``None`` for none.

    Returns:
        The VMAF score, or ``None`` when no FFmpeg with libvmaf is available (never 0 for "unavailable").

    Raises:
        FileNotFoundError: a video file does not exist.
        ValueError: a file has no video stream, or ``n_threads < 1``.
        RuntimeError: FFmpeg failed, or its log had no pooled VMAF.
    """
    for path in (distorted_path, reference_path):
        if not os.path.isfile(os.fspath(path)):
            raise FileNotFoundError(f"no such video file: {os.fspath(path)}")
    if n_threads < 1:
        raise ValueError(f"n_threads must be >= 1, got {n_threads}.")
    executable = find_vmaf_ffmpeg(ffmpeg)
    if executable is None:
        return None
    graph = _filter_graph(_frame_size(distorted_path), _frame_size(reference_path), "vmaf.json", n_threads)
    with tempfile.TemporaryDirectory(prefix="stn_stab_vmaf_") as workdir:
        # Run inside the temporary directory so that log_path needs no escaping in the filter graph.
        command = [executable, "-hide_banner", "-nostdin", "-loglevel", "error",
                   "-i", os.path.abspath(os.fspath(distorted_path)),
                   "-i", os.path.abspath(os.fspath(reference_path)),
                   "-filter_complex", graph, "-an", "-f", "null", "-"]
        result = subprocess.run(command, capture_output=True, text=True, cwd=workdir, timeout=timeout_s,
                                check=False)
        log_path = os.path.join(workdir, "vmaf.json")
        if result.returncode != 0 or not os.path.isfile(log_path):
            raise RuntimeError(f"ffmpeg libvmaf failed (exit {result.returncode}): {result.stderr[-2000:]}")
        with open(log_path, encoding="utf-8") as log:
            report = json.load(log)
    try:
        return float(report["pooled_metrics"]["vmaf"]["mean"])
    except (KeyError, TypeError) as err:
        raise RuntimeError(f"the libvmaf log has no pooled VMAF mean: {sorted(report)}") from err
