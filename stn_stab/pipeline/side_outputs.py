"""The side outputs of a stabilised file: the per-frame transforms (``.json`` / ``.csv``) and the camera-path
plot (``.png``)."""

import csv
import json
import math
from fractions import Fraction
from typing import List, Optional, Tuple

import torch
from torch import Tensor

from stn_stab.pipeline.errors import StabilizeError
from stn_stab.planning.camera_path import accumulate_path, path_from_homographies

__all__ = ["camera_paths", "pyplot", "write_plot", "write_transforms"]


def pyplot():
    """matplotlib's pyplot on the file-only Agg backend (fails early, before any work, when missing)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise StabilizeError("--plot needs matplotlib: pip install 'stn_stab[plot]'") from None
    return plt


def camera_paths(past_homo_cur: Tensor, corrections: Tensor, height: int, width: int) -> Tuple[Tensor, Tensor]:
    """Raw and smoothed camera paths ``(T, 4)``: ``(log scale, angle (rad), x (px), y (px))`` of frame 0 -> t.

    Args:
        past_homo_cur: ``(T, L, 3, 3)`` lagged motion whose first lag is 1 (true of every planner).
        corrections: ``(T, 3, 3)`` ``stable_homo_cur``.
        height: frame height in pixels.
        width: frame width in pixels.
    """
    first_homo_cur = accumulate_path(past_homo_cur[1:, 0].double().cpu())
    first_homo_stable = first_homo_cur @ torch.linalg.inv(corrections.double().cpu())
    raw = path_from_homographies(first_homo_cur, "similarity", height, width)
    smooth = path_from_homographies(first_homo_stable, "similarity", height, width)
    return raw, smooth


def write_transforms(path: str, corrections: Tensor, raw_path: Tensor, smooth_path: Tensor, pts: List[int],
                     time_base: Fraction) -> None:
    """Write the per-frame corrections and camera paths to ``path`` (``.json`` or ``.csv``), one entry per frame.

    Args:
        path: the file to write (its extension picks the format).
        corrections: ``(T, 3, 3)`` pixel homographies mapping input frame ``t`` to output frame ``t``, before
            the border crop.
        raw_path: ``(T, 4)`` the camera path of the input (:func:`camera_paths`).
        smooth_path: ``(T, 4)`` the smoothed camera path of the output.
        pts: the ``T`` timestamps, in ``time_base`` units.
        time_base: unit of ``pts`` in seconds.
    """
    def number(value: Tensor) -> Optional[float]:  # JSON has no NaN: a (never expected) one becomes null
        value = float(value)
        return round(value, 9) if math.isfinite(value) else None

    rows = []
    for t in range(corrections.shape[0]):
        rows.append({
            "frame": t, "pts": int(pts[t]), "time_s": round(float(pts[t] * time_base), 6),
            "correction": [number(v) for v in corrections[t].reshape(-1)],
            "raw_x": number(raw_path[t, 2]), "raw_y": number(raw_path[t, 3]), "raw_angle": number(raw_path[t, 1]),
            "smooth_x": number(smooth_path[t, 2]), "smooth_y": number(smooth_path[t, 3]),
            "smooth_angle": number(smooth_path[t, 1]),
        })
    path_keys = ("raw_x", "raw_y", "raw_angle", "smooth_x", "smooth_y", "smooth_angle")
    if path.lower().endswith(".json"):
        with open(path, "w") as fh:
            json.dump({"convention": "correction: row-major 3x3 homography mapping input-frame pixels to "
                                     "output-frame pixels (before the border crop); path: x, y in px, angle in "
                                     "rad, of frame t relative to frame 0",
                       "time_base": str(time_base), "num_frames": len(rows), "frames": rows},
                      fh, indent=1, allow_nan=False)
        return
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["frame", "pts", "time_s"] + [f"h{i}{j}" for i in range(1, 4) for j in range(1, 4)]
                        + list(path_keys))
        for r in rows:
            writer.writerow([r["frame"], r["pts"], r["time_s"]] + r["correction"] + [r[k] for k in path_keys])


def write_plot(path: str, raw_path: Tensor, smooth_path: Tensor, time_s: List[float]) -> None:
    """Camera path plot (PNG): raw vs smoothed x, y and rotation against time."""
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    try:
        for ax, col, label in zip(axes, (2, 3, 1), ("x (px)", "y (px)", "rotation (deg)"), strict=True):
            scale = 180.0 / math.pi if col == 1 else 1.0
            ax.plot(time_s, (raw_path[:, col] * scale).tolist(), label="raw", lw=1)
            ax.plot(time_s, (smooth_path[:, col] * scale).tolist(), label="smoothed", lw=1.5)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[0].legend()
        axes[0].set_title("camera path")
        axes[-1].set_xlabel("time (s)")
        fig.tight_layout()
        fig.savefig(path, dpi=100, format="png")
    finally:
        plt.close(fig)
