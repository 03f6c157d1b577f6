"""``python -m stn_stab stabilize INPUT -o OUTPUT``: a shaky video file in, a stable one out.

Two streaming passes over the file (motion, then rendering) with the small camera path planned in
between, so memory does not grow with the video's length. Audio, frame count, timestamps (variable frame
rate too) and rotation metadata are kept. The output is written to a temporary file and renamed at the
end: a failure never leaves a partial file, and the input is only ever opened for reading.
"""

import argparse
import csv
import json
import os
import sys
import warnings
from typing import List, Optional

import torch
from tqdm import tqdm

from stn_stab.io import VideoError, VideoReader, VideoWriter, check_output_path, probe_video
from stn_stab.motion.estimator import MotionEstimator
from stn_stab.planning.camera_path import accumulate_path, path_from_homographies
from stn_stab.stabilizer import StabilizerModule, describe
from stn_stab.streaming import estimate_stream, render_stream
from stn_stab.systems import DEFAULT_METHOD, FILTERS, METHODS, build_stabilizer

MIN_SIZE = 32  # smaller frames carry too little detail for the 160x120 network


class StabilizeError(Exception):
    """A user-facing error: printed as one line, exit code 2."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="input video file (never modified)")
    parser.add_argument("-o", "--output", required=True, help="output video (.mp4, .mov, .mkv, .m4v)")
    parser.add_argument("--method", default=DEFAULT_METHOD, choices=list(METHODS),
                        help=f"stabilisation system (default {DEFAULT_METHOD})")
    parser.add_argument("--filter", dest="filter_name", default=None, choices=FILTERS,
                        help="path filter of the *-filter methods")
    parser.add_argument("--level", type=float, default=None,
                        help="filter level as in the thesis's Table 7.1 (cut-off in 1/100 Hz, sigma in frames, "
                             "Kalman R/Q ratio)")
    parser.add_argument("--crop", type=float, default=0.1, help="border crop ratio, both sides together (0.1)")
    parser.add_argument("--device", default="cpu", help="torch device: cpu, cuda, cuda:1, ...")
    parser.add_argument("--batch-size", type=int, default=32, help="frames decoded per batch")
    parser.add_argument("--refine", type=int, default=1, help="iterative refinement steps of the STN (1)")
    parser.add_argument("--weights", default=None, help="localisation weights (default: the shipped ones)")
    parser.add_argument("--crf", type=int, default=18, help="H.264 quality (lower is better, 18)")
    parser.add_argument("--transforms", default=None, help="write per-frame transforms to this .json or .csv")
    parser.add_argument("--plot", default=None, help="write a camera-path plot (raw vs smoothed) to this .png")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def _check_args(args: argparse.Namespace) -> None:
    if args.batch_size < 1:
        raise StabilizeError(f"--batch-size must be >= 1, got {args.batch_size}")
    if args.refine < 0:
        raise StabilizeError(f"--refine must be >= 0, got {args.refine}")
    if not 0.0 <= args.crop < 0.9:
        raise StabilizeError(f"--crop must be in [0, 0.9), got {args.crop}")
    for path, exts in ((args.transforms, (".json", ".csv")), (args.plot, (".png",))):
        if path is not None and os.path.splitext(path)[1].lower() not in exts:
            raise StabilizeError(f"{path}: expected one of {', '.join(exts)}")


def _device(name: str) -> torch.device:
    try:
        device = torch.device(name)
    except RuntimeError as err:
        raise StabilizeError(f"--device {name}: {err}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise StabilizeError(f"--device {name}: CUDA is not available on this machine")
    return device


def write_transforms(path: str, corrections: torch.Tensor, raw_path: torch.Tensor, smooth_path: torch.Tensor,
                     pts: List[int]) -> None:
    """Per-frame corrections (3x3, frame -> output) and the raw / smoothed x, y, angle path."""
    rows = []
    for t in range(corrections.shape[0]):
        rows.append({
            "frame": t, "pts": pts[t] if t < len(pts) else None,
            "correction": [round(float(v), 8) for v in corrections[t].reshape(-1)],
            "raw_x": float(raw_path[t, 2]), "raw_y": float(raw_path[t, 3]), "raw_angle": float(raw_path[t, 1]),
            "smooth_x": float(smooth_path[t, 2]), "smooth_y": float(smooth_path[t, 3]),
            "smooth_angle": float(smooth_path[t, 1]),
        })
    tmp = path + ".tmp"
    if path.lower().endswith(".json"):
        with open(tmp, "w") as fh:
            json.dump({"convention": "correction maps input-frame pixels to output-frame pixels (before crop); "
                                     "path: x, y in px, angle in rad, frame t relative to frame 0",
                       "frames": rows}, fh, indent=1)
    else:
        with open(tmp, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(["frame", "pts"] + [f"h{i}{j}" for i in range(1, 4) for j in range(1, 4)]
                            + ["raw_x", "raw_y", "raw_angle", "smooth_x", "smooth_y", "smooth_angle"])
            for r in rows:
                writer.writerow([r["frame"], r["pts"]] + r["correction"]
                                + [r[k] for k in ("raw_x", "raw_y", "raw_angle", "smooth_x", "smooth_y",
                                                  "smooth_angle")])
    os.replace(tmp, path)


def write_plot(path: str, raw_path: torch.Tensor, smooth_path: torch.Tensor, fps: float) -> None:
    """Camera path plot: raw vs smoothed x, y and rotation."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise StabilizeError("--plot needs matplotlib: pip install 'stn_stab[plot]'") from None
    time_s = torch.arange(raw_path.shape[0]) / fps
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for ax, col, label in zip(axes, (2, 3, 1), ("x (px)", "y (px)", "rotation (deg)"), strict=True):
        scale = 57.29577951308232 if col == 1 else 1.0
        ax.plot(time_s, raw_path[:, col] * scale, label="raw", lw=1)
        ax.plot(time_s, smooth_path[:, col] * scale, label="smoothed", lw=1.5)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend()
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)


def stabilize_file(args: argparse.Namespace) -> dict:
    """Stabilise ``args.input`` into ``args.output``; returns a summary dict. Raises StabilizeError/VideoError."""
    _check_args(args)
    info = probe_video(args.input, min_frames=2)
    if info.width < MIN_SIZE or info.height < MIN_SIZE:
        raise StabilizeError(f"{args.input}: frames too small ({info.width}x{info.height}); "
                             f"need at least {MIN_SIZE}x{MIN_SIZE}")
    check_output_path(args.input, args.output)
    device = _device(args.device)
    estimator = MotionEstimator.pretrained(refine_iterations=args.refine, weights=args.weights)
    try:
        module: StabilizerModule = build_stabilizer(args.method, args.filter_name, args.level, fps=info.fps,
                                                    estimator=estimator, crop_ratio=args.crop)
    except ValueError as err:
        raise StabilizeError(str(err)) from None
    module = module.to(device).eval()
    total = info.num_frames
    show = not args.quiet

    def frames_of(reader: VideoReader, pts: Optional[List[int]] = None):
        for batch in reader:
            if pts is not None:
                pts.extend(batch.pts)
            yield batch.frames

    # pass 1: motion
    pts: List[int] = []
    with tqdm(total=total, desc="1/2 motion", unit="frame", disable=not show) as bar:
        reader = VideoReader(args.input, device=device, batch_size=args.batch_size)
        motion = estimate_stream(frames_of(reader, pts), estimator, module.lags(), on_batch=bar.update)
    num_frames = motion.past_homo_cur.shape[0]
    if num_frames < 2:
        raise StabilizeError(f"{args.input}: only {num_frames} decodable frame(s); need at least 2")
    if motion.num_replaced:
        warnings.warn(f"{motion.num_replaced} motion estimate(s) were non-finite or degenerate and were "
                      "replaced by no motion", RuntimeWarning, stacklevel=1)
    # plan: the whole path is small (T x L x 3 x 3)
    with torch.no_grad():
        corrections = module.plan(motion.past_homo_cur, motion.valid, info.height, info.width)
    out_h, out_w = module.output_size(info.height, info.width)
    # pass 2: render and encode
    with tqdm(total=num_frames, desc="2/2 render", unit="frame", disable=not show) as bar:
        reader = VideoReader(args.input, device=device, batch_size=args.batch_size)
        with VideoWriter(args.output, fps=info.fps_fraction, width=out_w, height=out_h, crf=args.crf,
                         time_base=info.time_base, rotation=info.rotation or None,
                         audio_from=args.input if info.has_audio else None) as writer:
            start = 0
            for rendered in render_stream(frames_of(reader), module, corrections):
                writer.write(rendered.clamp(0, 1).cpu(), pts=pts[start:start + rendered.shape[0]])
                start += rendered.shape[0]
                bar.update(rendered.shape[0])
    if args.transforms or args.plot:
        # every planner's first lag is 1, so the raw path is the accumulated lag-1 motion
        first_homo_cur = accumulate_path(motion.past_homo_cur[1:, 0].double().cpu())
        first_homo_stable = first_homo_cur @ torch.linalg.inv(corrections.double().cpu())
        raw = path_from_homographies(first_homo_cur, "similarity", info.height, info.width)
        stable_path = path_from_homographies(first_homo_stable, "similarity", info.height, info.width)
        if args.transforms:
            write_transforms(args.transforms, corrections.cpu(), raw, stable_path, pts)
        if args.plot:
            write_plot(args.plot, raw, stable_path, info.fps)
    return {"frames": num_frames, "size_in": (info.width, info.height), "size_out": (out_w, out_h),
            "system": describe(module), "audio": info.has_audio, "replaced": motion.num_replaced}


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="stn-stab stabilize", description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    return run(args)


def run(args: argparse.Namespace) -> int:
    """Run with parsed arguments; prints one line per error, returns the exit code."""
    try:
        summary = stabilize_file(args)
    except (VideoError, StabilizeError, FileNotFoundError, ValueError) as err:
        print(f"stn-stab: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("stn-stab: interrupted; no output written", file=sys.stderr)
        return 130
    if not args.quiet:
        print(f"{args.output}: {summary['frames']} frames, {summary['size_in'][0]}x{summary['size_in'][1]} -> "
              f"{summary['size_out'][0]}x{summary['size_out'][1]}, {summary['system']}"
              f"{', audio kept' if summary['audio'] else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
