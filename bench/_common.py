"""Shared helpers of the benchmark scripts: test photos, degradations, timing, process stats, reports.

Not part of the library (``bench/`` is not run by CI). Tensors are ``(B, C, H, W)`` float in ``[0, 1]``.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
from kornia.filters import gaussian_blur2d
from torch import Tensor

# one command's wall time and peak memory, measured as `stn-stab evaluate` measures its runs (re-exported)
from stn_stab.evaluation.process import ProcessStats, run_measured  # noqa: F401

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED_CLIPS = os.path.join(os.path.dirname(REPO_ROOT), "shared", "data", "clips")
RESULTS_DIR = os.path.join(REPO_ROOT, "bench", "results")

#: Natural photographs bundled with scikit-image (no download needed), none of them used in training.
#: Synthetic images (checkerboard, colorwheel, binary_blobs, logo, phantom...), binary masks (horse) and
#: tiny ones (microaneurysms 102x102, lfw faces 25x25) are left out.
SKIMAGE_PHOTOS: Tuple[str, ...] = (
    "astronaut", "coffee", "rocket", "motorcycle_left", "motorcycle_right", "chelsea", "camera", "cat",
    "coins", "page", "immunohistochemistry", "hubble_deep_field", "retina", "brick", "grass", "gravel",
    "moon", "text", "clock", "cell",
)

#: Photometric conditions of the alignment benchmark, in report order.
CONDITIONS: Tuple[str, ...] = ("clean", "dark", "blurred", "low_contrast")


def load_photos(names: Sequence[str] = SKIMAGE_PHOTOS) -> List[Tensor]:
    """The named ``skimage.data`` photographs as ``(3, H, W)`` float tensors in ``[0, 1]`` (grey repeated).

    ``motorcycle_left`` / ``motorcycle_right`` are the two views of ``skimage.data.stereo_motorcycle``.

    Raises:
        ValueError: an unknown name.
    """
    import skimage.data

    images: List[Tensor] = []
    stereo: Optional[Tuple[np.ndarray, ...]] = None
    for name in names:
        if name in ("motorcycle_left", "motorcycle_right"):
            stereo = stereo if stereo is not None else skimage.data.stereo_motorcycle()
            array = stereo[0] if name == "motorcycle_left" else stereo[1]
        elif hasattr(skimage.data, name):
            array = getattr(skimage.data, name)()
        else:
            raise ValueError(f"unknown skimage.data image {name!r}")
        array = np.asarray(array)
        if array.dtype != np.uint8:
            raise ValueError(f"skimage.data.{name} is {array.dtype}, expected an 8-bit photograph")
        if array.ndim == 2:
            array = np.repeat(array[..., None], 3, axis=-1)
        image = torch.from_numpy(np.ascontiguousarray(array[..., :3])).permute(2, 0, 1).float() / 255.0
        images.append(image)
    return images


def quantize(images: Tensor) -> Tensor:
    """Round to 8-bit levels (as a decoded video frame): every method then sees exactly the same pixels."""
    return (images.clamp(0.0, 1.0) * 255.0).round() / 255.0


def degrade_pairs(ref: Tensor, cur: Tensor, condition: str, generator: torch.Generator) -> Tuple[Tensor, Tensor]:
    """Apply one photometric condition identically to both images of each pair, then quantise to 8 bits.

    The deterministic part (gamma, gain, blur, contrast compression around the pair's mean) is the same
    for ``ref`` and ``cur``; the sensor noise is drawn independently per image, as in consecutive frames.

    * ``clean``: unchanged;
    * ``dark``: gamma 2.5, gain 0.25, Gaussian noise sigma 0.01;
    * ``blurred``: Gaussian blur, sigma 1.5 px (kernel 11, reflected borders);
    * ``low_contrast``: compressed to 25 % around the pair's mean intensity, Gaussian noise sigma 0.005.

    Args:
        ref: ``(B, C, H, W)`` float in ``[0, 1]``.
        cur: ``(B, C, H, W)`` float in ``[0, 1]``.
        condition: one of :data:`CONDITIONS`.
        generator: the source of the noise (seed it per condition for reproducible results).

    Returns:
        ``(ref, cur)`` degraded, in ``[0, 1]`` on the 8-bit grid.

    Raises:
        ValueError: unknown condition or mismatched shapes.
    """
    if ref.shape != cur.shape or ref.dim() != 4:
        raise ValueError(f"ref and cur must both be (B, C, H, W), got {tuple(ref.shape)}, {tuple(cur.shape)}")
    pair = torch.stack([ref, cur], dim=1)                                   # (B, 2, C, H, W)
    if condition == "clean":
        out = pair
    elif condition == "dark":
        out = 0.25 * pair.clamp_min(0.0) ** 2.5
        out = out + 0.01 * torch.randn(out.shape, generator=generator, dtype=out.dtype)
    elif condition == "blurred":
        flat = pair.flatten(0, 1)
        out = gaussian_blur2d(flat, (11, 11), (1.5, 1.5), border_type="reflect").reshape(pair.shape)
    elif condition == "low_contrast":
        mean = pair.mean(dim=(1, 2, 3, 4), keepdim=True)
        out = mean + 0.25 * (pair - mean)
        out = out + 0.005 * torch.randn(out.shape, generator=generator, dtype=out.dtype)
    else:
        raise ValueError(f"unknown condition {condition!r}; choose one of {', '.join(CONDITIONS)}")
    out = quantize(out)
    return out[:, 0], out[:, 1]


def grey_uint8(images: Tensor) -> List[np.ndarray]:
    """``(B, 3, H, W)`` float RGB to ``B`` contiguous ``(H, W)`` uint8 grey arrays (ITU-R 601 luma, as
    :func:`stn_stab.motion.localization.prepare_frames` and ``cv2.COLOR_RGB2GRAY``)."""
    weights = torch.tensor([0.299, 0.587, 0.114], dtype=images.dtype).view(1, 3, 1, 1)
    grey = (images * weights).sum(dim=1) if images.shape[1] == 3 else images[:, 0]
    array = (grey.clamp(0, 1) * 255.0).round().to(torch.uint8).numpy()
    return [np.ascontiguousarray(a) for a in array]


def median_seconds(run: Callable[[], Any], repeats: int = 3, warmup: int = 0) -> Tuple[float, Any]:
    """Median wall time of ``repeats`` calls of ``run`` (after ``warmup`` untimed ones) and the first result."""
    for _ in range(warmup):
        run()
    times: List[float] = []
    first: Any = None
    for i in range(max(repeats, 1)):
        start = time.perf_counter()
        result = run()
        times.append(time.perf_counter() - start)
        if i == 0:
            first = result
    return statistics.median(times), first




def _child_pids(pid: int) -> List[int]:
    children: List[int] = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as fh:
                children += [int(c) for c in fh.read().split()]
    except OSError:  # ended meanwhile
        pass
    return children


def _pss_kb(pid: int) -> Optional[int]:
    try:
        with open(f"/proc/{pid}/smaps_rollup") as fh:
            for line in fh:
                if line.startswith("Pss:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def tree_memory_supported() -> bool:
    """Whether :func:`run_tree_memory` can measure here (Linux's ``smaps_rollup`` and ``children`` files)."""
    return os.path.exists(f"/proc/{os.getpid()}/smaps_rollup") and os.path.exists(
        f"/proc/{os.getpid()}/task/{os.getpid()}/children")


def run_tree_memory(cmd: Sequence[str], env: Optional[Dict[str, str]] = None, cwd: Optional[str] = None,
                    interval_s: float = 0.02) -> float:
    """Run ``cmd`` to completion and return the peak, over time, of the summed PSS of its process tree (MB).

    ``/usr/bin/time``'s maximum RSS is that of the largest single process, and counts shared pages whole: a
    command that forks (our decoding process) or shares memory is judged better by the proportional set size
    (shared pages split between the processes mapping them) summed over every process, sampled every
    ``interval_s``. Reading ``smaps_rollup`` walks the page tables, which costs CPU: use it in a run of its own,
    not in a timed one.

    Raises:
        RuntimeError: the command failed.
    """
    full_env = dict(os.environ)
    full_env.update(env or {})
    with tempfile.TemporaryFile() as errors:  # a file, not a pipe: a pipe left unread can fill and block
        proc = subprocess.Popen(list(cmd), env=full_env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=errors)
        peak_kb = 0
        while proc.poll() is None:
            tree, i = [proc.pid], 0
            while i < len(tree):
                tree += _child_pids(tree[i])
                i += 1
            peak_kb = max(peak_kb, sum(kb for kb in map(_pss_kb, tree) if kb is not None))
            time.sleep(interval_s)
        if proc.returncode != 0:
            errors.seek(0)
            message = errors.read().decode(errors="replace").strip()[-300:]
            raise RuntimeError(f"{cmd[0]} exited with {proc.returncode}: {message}")
    return peak_kb / 1024.0


def ffmpeg_exe() -> str:
    """The ffmpeg binary shipped with ``imageio-ffmpeg`` (built with libvidstab and libvmaf)."""
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe()


def machine_info(threads: int) -> Dict[str, Any]:
    """Where the numbers were measured: CPU, cores, library versions, threads used."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import cv2

    return {"cpu": cpu, "cores": os.cpu_count(), "threads": threads, "python": sys.version.split()[0],
            "torch": torch.__version__, "opencv": cv2.__version__,
            "utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}


def fmt(value: Any, digits: int = 3) -> str:
    """A table cell: floats with ``digits`` significant decimals, NaN as ``-``."""
    if isinstance(value, bool) or value is None:
        return "-" if value is None else str(value)
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        if not np.isfinite(value):
            return "-" if np.isnan(value) else str(value)
        if digits > 0 and value != 0 and (abs(value) >= 1e5 or abs(value) < 10 ** -digits):
            return f"{value:.{max(digits - 1, 1)}e}"
        return f"{value:.{digits}f}"
    return str(value)


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]], digits: int = 3) -> str:
    """A GitHub markdown table (first column left-aligned, the rest right-aligned)."""
    cells = [[fmt(v, digits) for v in row] for row in rows]
    lines = ["| " + " | ".join(headers) + " |",
             "|" + "|".join([":---"] + ["---:"] * (len(headers) - 1)) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in cells]
    return "\n".join(lines)


def write_report(markdown: str, data: Dict[str, Any], out: str) -> str:
    """Write ``markdown`` to ``out`` and ``data`` as JSON next to it (same name, ``.json``); returns that path."""
    folder = os.path.dirname(os.path.abspath(out))
    os.makedirs(folder, exist_ok=True)
    with open(out, "w") as fh:
        fh.write(markdown.rstrip() + "\n")
    json_path = os.path.splitext(out)[0] + ".json"
    with open(json_path, "w") as fh:
        json.dump(data, fh, indent=1, default=_json_default)
    return json_path


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, Tensor):
        return value.tolist()
    return str(value)
