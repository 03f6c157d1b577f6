"""End-to-end speed and quality of ``python -m stn_stab stabilize`` against ffmpeg's vid.stab and deshake.

Speed: a 1280x720, 30 fps clip made on the fly (``../shared/data/clips/bikes.mp4`` scaled to cover 720p,
looped, shaken with known jitter; a procedural scene when the clip is absent), one per ``--durations``
(10 s and 60 s: peak memory must not grow with the length). Each system runs on the same file and is timed
from process start to the closed output file (vid.stab: both passes); frames per second, the ratio to
vid.stab and the peak RSS (``/usr/bin/time -v``) are reported.

Quality: the shared clips (bikes 640x272, carphone 176x144) and a static-camera clip (one bikes frame
repeated) are shaken with known motion (Algorithm 1: ``make_unsteady_video``, default
``random_shake_path``, seeded, ``crop_ratio=0``) and encoded losslessly; the ground truth goes through the
same lossless 4:2:0 encode. Every system stabilises the same input: ours (each ``--methods``), vid.stab and
deshake with defaults, the LearnOpenCV optical-flow recipe, and the oracle that undoes the true shake. All
outputs are compared in the central region that a 10 % border crop keeps (centre crop to 90 %): SSIM and
MSE against the ground truth, feature displacement dx / dy (fractions of width / height), stability score,
cropping ratio and distortion (``stn_stab.metrics``, as ``evaluate_video_pair`` defines them).

Run (see bench/README.md for durations)::

    PYTHONPATH=. python bench/bench_video.py [--methods M ...] [--clips bikes carphone static]
        [--durations 10 60] [--skip-speed] [--skip-quality] [--threads 2]
"""

from __future__ import annotations

import argparse
import compileall
import math
import os
import subprocess
import sys
import tempfile
import time
import warnings
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

import cv2
import numpy as np
import torch
from _common import (
    REPO_ROOT,
    RESULTS_DIR,
    SHARED_CLIPS,
    ProcessStats,
    ffmpeg_exe,
    machine_info,
    markdown_table,
    run_measured,
    run_tree_memory,
    tree_memory_supported,
    write_report,
)
from kornia.geometry.transform import warp_perspective
from torch import Tensor

import stn_stab
from stn_stab.data.jitter import random_shake_path, shake_to_homography
from stn_stab.data.procedural import render_scene_video
from stn_stab.data.synthetic_video import make_unsteady_video, undo_shake
from stn_stab.io import VideoReader, VideoWriter, probe_video
from stn_stab.metrics.functional import (
    cropping_ratio_from_homographies,
    distortion_from_homographies,
    estimate_homographies,
    feature_displacement,
    stability_score,
    video_mse,
    video_ssim,
)
from stn_stab.synthesis.crop import crop_size
from stn_stab.systems import DEFAULT_METHOD, METHODS

CROP_RATIO = 0.1          # our CLI's default border crop; every output is compared inside it
ENCODE = ["-c:v", "libx264", "-preset", "veryfast", "-crf", "18", "-pix_fmt", "yuv420p", "-an"]
BATCH = 16
VIDSTAB_SYSTEMS = ("vid.stab", "vid.stab-optzoom0", "vid.stab-x264-defaults")

#: quality clips: name -> (shared file, frames to use (None = all), static camera)
CLIPS: Dict[str, Tuple[str, Optional[int], bool]] = {
    "bikes": ("bikes.mp4", None, False),
    "carphone": ("carphone_pristine.mp4", None, False),
    "static": ("bikes.mp4", 150, True),
}
#: procedural stand-ins when a shared clip is absent: (frames, height, width, fps)
FALLBACK = {"bikes.mp4": (250, 272, 640, 25), "carphone_pristine.mp4": (120, 144, 176, 30)}


# ----------------------------------------------------------------------------------------------- clips

def read_video(path: str, max_frames: Optional[int] = None) -> Tensor:
    """All frames ``(T, 3, H, W)`` float in ``[0, 1]``."""
    batches = [b.frames for b in VideoReader(path, batch_size=64, max_frames=max_frames)]
    return torch.cat(batches)


def to_uint8(frames: Tensor) -> Tensor:
    return (frames.clamp(0, 1) * 255.0).round().to(torch.uint8)


def source_clip(file: str, max_frames: Optional[int] = None) -> Tuple[Tensor, float, str]:
    """A shared clip as uint8 frames ``(T, 3, H, W)``, its fps and where it came from (or a procedural
    stand-in of the same size when ``../shared/data/clips`` lacks it)."""
    path = os.path.join(SHARED_CLIPS, file)
    if os.path.isfile(path):
        return to_uint8(read_video(path, max_frames)), probe_video(path).fps, path
    frames, height, width, fps = FALLBACK[file]
    frames = frames if max_frames is None else min(frames, max_frames)
    video = render_scene_video(frames, height, width, torch.Generator().manual_seed(0))
    return to_uint8(video), float(fps), f"procedural scene {width}x{height} ({file} not found)"


def center_crop(frames: Tensor, height: int, width: int) -> Tensor:
    """The centred ``height x width`` window of ``(T, C, H, W)`` frames, at the offsets our border crop uses
    (``(H - height) // 2``: the extra row / column of an odd margin goes at the bottom / right)."""
    top, left = (frames.shape[-2] - height) // 2, (frames.shape[-1] - width) // 2
    return frames[..., top:top + height, left:left + width].contiguous()


def write_video(path: str, frames: Tensor, fps: float, crf: int) -> None:
    """Encode ``(T, 3, H, W)`` frames (float or uint8) with libx264 veryfast, yuv420p (``crf=0``: lossless)."""
    with VideoWriter(path, fps=fps, width=frames.shape[-1], height=frames.shape[-2], crf=crf) as writer:
        for start in range(0, frames.shape[0], 64):
            chunk = frames[start:start + 64]
            writer.write(chunk if chunk.dtype == torch.uint8 else chunk.clamp(0, 1))


def make_speed_clip(path: str, seconds: float, width: int, height: int, fps: int, seed: int) -> str:
    """bikes.mp4 scaled to cover ``width x height`` (centre crop), looped to ``seconds``, shaken with the
    default ``random_shake_path``, encoded with crf 18. One bilinear warp per frame does both."""
    source, _, origin = source_clip("bikes.mp4")
    num = int(round(seconds * fps))
    src_h, src_w = source.shape[-2:]
    scale = max(width / src_w, height / src_h)
    off_x, off_y = (src_w * scale - width) / 2.0, (src_h * scale - height) / 2.0
    # stable pixel = scale * (source pixel + 0.5) - 0.5 - offset (pixel centres, as a resize)
    stable_homo_src = torch.tensor([[scale, 0.0, 0.5 * scale - 0.5 - off_x],
                                    [0.0, scale, 0.5 * scale - 0.5 - off_y], [0.0, 0.0, 1.0]])
    shake = random_shake_path(num, torch.Generator().manual_seed(seed))
    shaky_homo_src = shake_to_homography(shake, height, width) @ stable_homo_src
    with VideoWriter(path, fps=fps, width=width, height=height, crf=18) as writer:
        for start in range(0, num, BATCH):
            stop = min(start + BATCH, num)
            frames = source[[t % source.shape[0] for t in range(start, stop)]].float() / 255.0
            shaky = warp_perspective(frames, shaky_homo_src[start:stop], (height, width), mode="bilinear",
                                     padding_mode="zeros", align_corners=True)
            writer.write(shaky.clamp(0, 1))
    print(f"  made {path}: {num} frames {width}x{height} from {origin}", flush=True)
    return path


class QualityClip(NamedTuple):
    """A shaken clip with known motion: the input file the systems read, and what they are judged by.

    Attributes:
        name: clip name.
        input_path: the losslessly encoded unstable clip.
        unstable: ``(T, 3, H, W)`` the decoded input.
        ground_truth: ``(T, 3, H, W)`` the stable frames through the same lossless 4:2:0 encode.
        shaky_homo_stable: ``(T, 3, 3)`` true shake in pixels (stable -> shaky).
        fps: frame rate.
        origin: where the stable frames came from.
    """

    name: str
    input_path: str
    unstable: Tensor
    ground_truth: Tensor
    shaky_homo_stable: Tensor
    fps: float
    origin: str


def make_quality_clip(name: str, workdir: str, seed: int, max_frames: Optional[int],
                      keep: bool = False) -> QualityClip:
    file, frames, static = CLIPS[name]
    limit = frames if max_frames is None else (max_frames if frames is None else min(frames, max_frames))
    source, fps, origin = source_clip(file, 1 if static else limit)
    if static:
        source = source[:1].expand(limit or 150, -1, -1, -1)
        origin = f"frame 0 of {origin}, repeated"
    stable = source.float() / 255.0
    generator = torch.Generator().manual_seed(seed + sorted(CLIPS).index(name))
    pair = make_unsteady_video(stable, generator, crop_ratio=0.0)
    input_path = os.path.join(workdir, f"{name}_shaky_{len(stable)}f_seed{seed}.mp4")
    gt_path = os.path.join(workdir, f"{name}_gt_{len(stable)}f.mp4")
    write_video(input_path, pair.unstable, fps, crf=0)
    write_video(gt_path, stable, fps, crf=0)
    ground_truth = read_video(gt_path)
    if not keep:
        os.remove(gt_path)
    return QualityClip(name, input_path, read_video(input_path), ground_truth, pair.shaky_homo_stable, fps, origin)


# --------------------------------------------------------------------------------------------- systems

def ours_command(method: str, inp: str, out: str) -> List[str]:
    # "method:filter:level" runs a *-filter method with another filter / level
    name, *variant = method.split(":")
    extra = ["--filter", variant[0]] + (["--level", variant[1]] if len(variant) > 1 else []) if variant else []
    return [sys.executable, "-m", "stn_stab", "stabilize", inp, "-o", out, "--method", name, "--quiet", "-y"] + extra


def ffmpeg_command(inp: str, out: Optional[str], vf: str, threads: int, encode: Sequence[str] = ENCODE) -> List[str]:
    """ffmpeg with ``threads`` threads; with none of its thread options (its defaults) when that is every core.
    ``encode``: the output options (default: :data:`ENCODE`, every output's; empty: ffmpeg's own defaults)."""
    tail = ["-f", "null", "-"] if out is None else [*encode, out]
    if threads == os.cpu_count():
        return [ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-nostdin", "-y", "-i", inp, "-vf", vf, *tail]
    return [ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-nostdin", "-y", "-threads", str(threads),
            "-i", inp, "-filter_threads", str(threads), "-vf", vf, "-threads", str(threads), *tail]


def thread_env(threads: int) -> Dict[str, str]:
    return {"OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads),
            "PYTHONPATH": REPO_ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}


def system_commands(system: str, inp: str, out: str, workdir: str, threads: int) -> List[List[str]]:
    """The command(s) that run one system on ``inp``, in order (vid.stab: detect, then transform)."""
    if system in VIDSTAB_SYSTEMS:
        trf = _transforms_file(out, workdir)
        options = ":optzoom=0" if system.endswith("optzoom0") else ""
        # the literal `ffmpeg -i IN -vf vidstabtransform OUT.mp4`: ffmpeg's libx264 defaults (preset medium, CRF 23)
        encode = [] if system == "vid.stab-x264-defaults" else ENCODE
        return [ffmpeg_command(inp, None, f"vidstabdetect=result={trf}", threads),
                ffmpeg_command(inp, out, f"vidstabtransform=input={trf}{options}", threads, encode)]
    if system == "deshake":
        return [ffmpeg_command(inp, out, "deshake", threads)]
    if system == "opencv-recipe":
        return [[sys.executable, os.path.abspath(__file__), "--opencv-recipe", inp, out]]
    return [ours_command(system, inp, out)]


def run_system(system: str, inp: str, out: str, workdir: str, threads: int) -> ProcessStats:
    """Run one system as separate process(es) on ``inp``; wall time and peak RSS over all its passes."""
    runs: List[ProcessStats] = []
    for cmd in system_commands(system, inp, out, workdir, threads):
        runs.append(run_measured(cmd, thread_env(threads), cwd=REPO_ROOT))
        if runs[-1].returncode != 0:
            break
    _remove_side_files(system, out, workdir)
    last = runs[-1]
    return ProcessStats(sum(r.wall_s for r in runs), max(r.peak_rss_mb for r in runs), last.returncode, last.stderr)


def system_tree_memory(system: str, inp: str, out: str, workdir: str, threads: int) -> float:
    """Peak summed PSS of the process tree of one system (MB; the largest of its passes), :func:`run_tree_memory`."""
    try:
        return max(run_tree_memory(cmd, thread_env(threads), cwd=REPO_ROOT)
                   for cmd in system_commands(system, inp, out, workdir, threads))
    finally:
        _remove_side_files(system, out, workdir)


def _transforms_file(out: str, workdir: str) -> str:
    """vid.stab's transforms file (detect writes it, transform reads it) of the run that writes ``out``."""
    return os.path.join(workdir, os.path.basename(out) + ".trf")


def _remove_side_files(system: str, out: str, workdir: str) -> None:
    trf = _transforms_file(out, workdir)
    if system in VIDSTAB_SYSTEMS and os.path.exists(trf):
        os.remove(trf)


def _moving_average(curve: np.ndarray, radius: int) -> np.ndarray:
    # the recipe's smooth(): a box filter of 2 r + 1 taps over an edge-padded curve
    window = 2 * radius + 1
    kernel = np.ones(window) / window
    padded = np.pad(curve, (radius, radius), "edge")
    return np.convolve(padded, kernel, mode="same")[radius:-radius]


def opencv_recipe(inp: str, out: str, radius: int = 30, crop_ratio: float = CROP_RATIO) -> None:
    """The LearnOpenCV point-feature stabiliser ("Video Stabilization Using Point Feature Matching").

    ``goodFeaturesToTrack`` (200 corners, quality 0.01, distance 30, block 3) in frame ``t - 1``, tracked into
    frame ``t`` with ``calcOpticalFlowPyrLK``, ``estimateAffinePartial2D`` -> (dx, dy, angle); the cumulative
    trajectory is smoothed by a moving average of radius 30 and each frame is moved by ``smoothed -
    trajectory`` with ``warpAffine``. Two differences from the published code: frame ``t`` is corrected
    with its own trajectory (the recipe's loop applies frame ``t``'s correction plus the motion to ``t + 1``,
    a one-frame lag), and the border is cropped by ``crop_ratio`` like ours instead of a 4 % zoom. A pair
    without tracks keeps the identity. Same I/O as our CLI (PyAV reader, libx264 crf 18 veryfast writer).
    """
    info = probe_video(inp)
    motion = [np.zeros(3)]
    prev = None
    for batch in VideoReader(inp, batch_size=BATCH):
        for frame in to_uint8(batch.frames).permute(0, 2, 3, 1).numpy():
            grey = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
            if prev is not None:
                step = np.zeros(3)
                pts = cv2.goodFeaturesToTrack(prev, maxCorners=200, qualityLevel=0.01, minDistance=30, blockSize=3)
                if pts is not None:
                    nxt, status, _ = cv2.calcOpticalFlowPyrLK(prev, grey, pts, None)
                    good = status.reshape(-1) == 1
                    if good.sum() >= 3:
                        m, _ = cv2.estimateAffinePartial2D(pts[good], nxt[good])
                        if m is not None:
                            step = np.array([m[0, 2], m[1, 2], math.atan2(m[1, 0], m[0, 0])])
                motion.append(step)
            prev = grey
    trajectory = np.cumsum(np.stack(motion), axis=0)
    smoothed = np.stack([_moving_average(trajectory[:, i], radius) for i in range(3)], axis=1)
    correction = smoothed - trajectory
    out_h, out_w = crop_size(info.height, info.width, crop_ratio, True)
    top, left = (info.height - out_h) // 2, (info.width - out_w) // 2
    t = 0
    with VideoWriter(out, fps=info.fps_fraction, width=out_w, height=out_h, crf=18) as writer:
        for batch in VideoReader(inp, batch_size=BATCH):
            rendered = []
            for frame in to_uint8(batch.frames).permute(0, 2, 3, 1).numpy():
                dx, dy, da = correction[t]
                m = np.array([[math.cos(da), -math.sin(da), dx], [math.sin(da), math.cos(da), dy]])
                warped = cv2.warpAffine(frame, m, (info.width, info.height))
                rendered.append(warped[top:top + out_h, left:left + out_w])
                t += 1
            writer.write(torch.from_numpy(np.stack(rendered)).permute(0, 3, 1, 2))


def write_oracle(clip: QualityClip, out: str) -> None:
    """Undo the true shake exactly (the upper bound), cropped like ours and encoded like everyone."""
    out_h, out_w = crop_size(clip.unstable.shape[-2], clip.unstable.shape[-1], CROP_RATIO, True)
    restored = center_crop(undo_shake(clip.unstable, clip.shaky_homo_stable), out_h, out_w)
    write_video(out, restored, clip.fps, crf=18)


# ----------------------------------------------------------------------------------------------- speed

def speed(args: argparse.Namespace, systems: List[str]) -> Tuple[List[str], Dict]:
    width, height = (int(v) for v in args.speed_size.lower().split("x"))
    threads_note = " (every core: ffmpeg with its default thread options)" if args.threads == os.cpu_count() else ""
    md = ["## Speed (end to end, file to file)", "",
          f"{width}x{height}, 30 fps; wall time from process start to the closed output file (our CLI: Python "
          f"start-up, model load, both passes; vid.stab: detect + transform), {args.threads} threads "
          f"everywhere{threads_note}, libx264 veryfast crf 18 for every output. x vid.stab: fps relative to vid.stab "
          f"(> 1 = faster). Each system ran {args.repeats} times, in interleaved rounds (the machine's speed "
          "drifts), each round starting one system later than the one before; the wall time is the median, the "
          "range the fastest and slowest run, the peak RSS the largest "
          "(`/usr/bin/time`: of the largest single process). *Per round*: vid.stab's wall divided by the system's "
          "in the same round. *PSS of all its processes*: one more, untimed run of each system, sampling the "
          "proportional set size of every process of the command every 20 ms (shared pages split between the "
          "processes sharing them) and summing (our CLI forks a decoding process; `--no-tree-memory` skips it).",
          ""]
    # stn_stab's bytecode as an installed package has it (pip compiles what it installs; Python caches an editable
    # install's on first import), which PYTHONDONTWRITEBYTECODE, set on this project's machines, would prevent:
    # every run would compile the CLI's 57 modules again (~50 ms)
    compiled = compileall.compile_dir(os.path.dirname(stn_stab.__file__), quiet=1)
    md += [f"stn_stab's bytecode compiled before the runs (`compileall`{'' if compiled else ', which failed'}), as "
           "an installed package has it.", ""]
    floor = run_measured([sys.executable, "-c", "import stn_stab.systems"], thread_env(args.threads))
    md += [f"Python start-up floor (`python -c 'import stn_stab.systems'`): {floor.wall_s:.2f} s, "
           f"{floor.peak_rss_mb:.0f} MB peak RSS (torch {torch.__version__}); our CLI and the OpenCV recipe "
           "(same PyAV I/O) pay it, ffmpeg does not.", ""]
    data: Dict[str, Dict] = {"startup_floor": {"wall_s": floor.wall_s, "peak_rss_mb": floor.peak_rss_mb}}
    long_methods = args.methods if args.long_methods is None else args.long_methods
    for seconds in args.durations:
        clip = os.path.join(args.workdir, f"speed_{width}x{height}_{seconds:g}s_seed{args.seed}.mp4")
        if not os.path.isfile(clip):
            make_speed_clip(clip, seconds, width, height, 30, args.seed)
        frames = probe_video(clip).num_frames
        rows: Dict[str, Dict] = {}
        longer = seconds > min(args.durations)
        timed = [s for s in systems if s not in ("oracle", "input")
                 and not (longer and s in METHODS and s not in long_methods)]
        # the wall of each round, None where it failed: a ratio compares two systems within one round
        walls: Dict[str, List[Optional[float]]] = {s: [] for s in timed}
        # round robin: every system sees the same (shared, noisy) machine in each round
        for repeat in range(args.repeats):
            # each round starts one system later: every system runs in every place of the order (a run can slow
            # the next one down, e.g. while the kernel reclaims the memory of the one before)
            shift = repeat % len(timed)
            for system in timed[shift:] + timed[:shift]:
                out = os.path.join(args.workdir, f"speed_out_{system}.mp4")
                stats = run_system(system, clip, out, args.workdir, args.threads)
                row = rows.setdefault(system, {"peak_rss_mb": 0.0, "returncode": 0})
                row["peak_rss_mb"] = max(row["peak_rss_mb"], stats.peak_rss_mb)
                row["returncode"] = row["returncode"] or stats.returncode
                if stats.returncode != 0 or not os.path.isfile(out):
                    row["error"] = stats.stderr.strip()[-500:]
                    walls[system].append(None)
                else:
                    row["frames_out"] = probe_video(out).num_frames
                    os.remove(out)
                    walls[system].append(stats.wall_s)
                print(f"  {seconds:g} s, round {repeat + 1}/{args.repeats}: {system}: {stats.wall_s:.1f} s, "
                      f"{stats.peak_rss_mb:.0f} MB" + (f" FAILED: {row['error']}" if "error" in row else ""),
                      flush=True)
        for system, row in rows.items():
            times = sorted(w for w in walls[system] if w is not None)
            row["wall_s_rounds"] = walls[system]
            row["wall_s_runs"] = times
            row["wall_s"] = float(np.median(times)) if times else float("nan")
            row["fps"] = frames / row["wall_s"] if times else float("nan")
            row["ratio_rounds"] = [b / w for b, w in zip(walls.get("vid.stab", []), walls[system], strict=False)
                                   if b is not None and w is not None]
        if args.tree_memory and tree_memory_supported():
            for system, row in rows.items():  # untimed runs of their own: sampling /proc costs CPU
                out = os.path.join(args.workdir, f"speed_out_{system}.mp4")
                try:
                    row["tree_pss_mb"] = system_tree_memory(system, clip, out, args.workdir, args.threads)
                except RuntimeError as err:
                    row["tree_pss_error"] = str(err)
                if os.path.exists(out):
                    os.remove(out)
                print(f"  {seconds:g} s, memory run: {system}: {row.get('tree_pss_mb', float('nan')):.0f} MB PSS",
                      flush=True)
        base = rows.get("vid.stab", {}).get("fps", float("nan"))

        def per_round(ratios: List[float]) -> str:
            if not ratios:
                return "-"
            return f"{float(np.median(ratios)):.2f} ({min(ratios):.2f}-{max(ratios):.2f})"

        table = [[_label(s), frames, r["wall_s"], f"{min(r['wall_s_runs'], default=float('nan')):.2f}-"
                  f"{max(r['wall_s_runs'], default=float('nan')):.2f}", r["fps"], r["fps"] / base,
                  per_round(r["ratio_rounds"]), r["peak_rss_mb"], r.get("tree_pss_mb", float("nan"))]
                 for s, r in rows.items()]
        md += [f"### {seconds:g} s ({frames} frames)", "",
               markdown_table(["system", "frames", f"wall (s), median of {args.repeats}", "range (s)", "fps",
                               "x vid.stab", "x vid.stab per round: median (range)", "peak RSS (MB)",
                               "peak PSS of all its processes (MB)"], table, 2),
               ""]
        data[f"{seconds:g}s"] = {"frames": frames, "clip": clip, "systems": rows}
    if len(args.durations) > 1:
        keys = [f"{s:g}s" for s in args.durations]
        table = [[_label(s)] + [data[k]["systems"].get(s, {}).get("peak_rss_mb", float("nan")) for k in keys]
                 for s in systems if s in data[keys[-1]]["systems"]]
        md += ["### Peak RSS (MB) by clip length", "",
               "Streaming: memory should not grow with the length of the video.", "",
               markdown_table(["system", *keys], table, 0), ""]
    return md, data


# --------------------------------------------------------------------------------------------- quality

QUALITY_COLUMNS = [("ssim", "SSIM", "higher"), ("mse", "MSE", "lower"), ("dx", "dx", "lower"), ("dy", "dy", "lower"),
                   ("stability", "stability", "higher"), ("cropping_ratio", "cropping", "higher"),
                   ("distortion", "distortion", "higher")]


def evaluate_output(path: str, clip: QualityClip) -> Dict[str, float]:
    """Metrics of one output file inside the common 90 % centre region, frame-aligned with the ground truth."""
    height, width = clip.unstable.shape[-2:]
    out_h, out_w = crop_size(height, width, CROP_RATIO, True)
    output = read_video(path)
    num = min(output.shape[0], clip.ground_truth.shape[0])
    if output.shape[-2] < out_h or output.shape[-1] < out_w:
        raise ValueError(f"{path}: output {tuple(output.shape[-2:])} smaller than the common {out_h}x{out_w}")
    output = center_crop(output[:num], out_h, out_w)
    ground_truth = center_crop(clip.ground_truth[:num], out_h, out_w)
    return quality_metrics(output, ground_truth, clip.unstable[:num])


def quality_metrics(output: Tensor, ground_truth: Tensor, unstable: Tensor) -> Dict[str, float]:
    """The metrics of the table, with the definitions of :func:`stn_stab.metrics.evaluate_video_pair`
    (cropping: mean over frames, distortion: worst frame), without its slow extras (ResPrev, ITF).

    Args:
        output: ``(T, 3, h, w)`` stabilised frames, cropped to the common region.
        ground_truth: ``(T, 3, h, w)`` the same region of the stable frames.
        unstable: ``(T, 3, H, W)`` the full input frames (for the input -> output homographies).
    """
    displacement = feature_displacement(output, ground_truth)
    scores = stability_score(output, detector="auto")
    out_homo_in, valid = estimate_homographies(unstable, output, detector="auto")
    cropping = cropping_ratio_from_homographies(out_homo_in)[valid]
    distortion = distortion_from_homographies(out_homo_in)[valid]
    nan = float("nan")
    return {
        "frames": output.shape[0],
        "ssim": float(video_ssim(output, ground_truth)), "mse": float(video_mse(output, ground_truth)),
        "dx": float(displacement["dx"]), "dy": float(displacement["dy"]),
        "dx_px": float(displacement["dx_px"]), "dy_px": float(displacement["dy_px"]),
        "feature_skipped_frames": int(displacement["num_skipped_frames"]),
        "stability": float(scores["stability"]), "stability_translation": float(scores["translation"]),
        "stability_rotation": float(scores["rotation"]), "stability_failed": int(scores["num_failed"]),
        "cropping_ratio": float(cropping.mean()) if cropping.numel() else nan,
        "cropping_ratio_min": float(cropping.min()) if cropping.numel() else nan,
        "distortion": float(distortion.min()) if distortion.numel() else nan,
        "distortion_mean": float(distortion.mean()) if distortion.numel() else nan,
        "homography_failed": int((~valid).sum()),
    }


def quality(args: argparse.Namespace, systems: List[str]) -> Tuple[List[str], Dict]:
    md = ["## Quality against ground truth (synthetic shake with known motion)", "",
          f"Shake: default `random_shake_path` (up to 1 deg, 3 % shift, 2 % zoom, EWMA 0.5), seed {args.seed}; "
          "input encoded losslessly (x264 crf 0, 4:2:0), ground truth through the same encode. All outputs "
          "libx264 crf 18, compared in the central region a 10 % border crop keeps. SSIM / MSE vs ground "
          "truth; dx / dy: feature displacement vs ground truth (fraction of width / height, lower is better); "
          "stability (Liu et al., higher is steadier), cropping ratio and distortion (input -> output "
          "homographies, 1 = none); fps: wall-clock frames per second on this clip (whole process).", ""]
    data: Dict[str, Dict] = {}
    summary: Dict[str, Dict[str, float]] = {}
    for name in args.clips:
        clip = make_quality_clip(name, args.workdir, args.seed, args.quality_frames, args.keep)
        height, width = clip.unstable.shape[-2:]
        num = clip.unstable.shape[0]
        print(f"  clip {name}: {num} frames {width}x{height} ({clip.origin})", flush=True)
        rows: Dict[str, Dict] = {}
        for system in systems:
            out = os.path.join(args.workdir, f"{name}__{system}.mp4")
            row: Dict = {}
            if system == "input":
                out = clip.input_path
            elif system == "oracle":
                write_oracle(clip, out)
            else:
                stats = run_system(system, clip.input_path, out, args.workdir, args.threads)
                row.update(wall_s=stats.wall_s, fps=num / stats.wall_s, peak_rss_mb=stats.peak_rss_mb)
                if stats.returncode != 0 or not os.path.isfile(out):
                    row["error"] = stats.stderr.strip()[-500:]
                    rows[system] = row
                    print(f"    {system}: FAILED {row['error']}", flush=True)
                    continue
            tic = time.perf_counter()
            row.update(evaluate_output(out, clip))
            if system != "input" and not args.keep:
                os.remove(out)
            rows[system] = row
            print(f"    {system}: SSIM {row['ssim']:.4f}, dx {row['dx']:.4f}, dy {row['dy']:.4f}, stability "
                  f"{row.get('stability', float('nan')):.3f} (metrics {time.perf_counter() - tic:.1f} s)",
                  flush=True)
        table = [[_label(s)] + [r.get(k, float("nan")) for k, _, _ in QUALITY_COLUMNS] + [r.get("fps", float("nan"))]
                 for s, r in rows.items()]
        md += [f"### {name}: {num} frames, {width}x{height}, {clip.fps:g} fps ({clip.origin})", "",
               markdown_table(["system"] + [h for _, h, _ in QUALITY_COLUMNS] + ["fps"], table, 4), ""]
        data[name] = {"frames": num, "size": [width, height], "fps": clip.fps, "origin": clip.origin,
                      "systems": rows}
        summary[name] = {s: r.get("ssim", float("nan")) for s, r in rows.items()}
        if not args.keep:
            os.remove(clip.input_path)
    if len(args.clips) > 1:
        table = [[_label(s)] + [summary[c].get(s, float("nan")) for c in args.clips] for s in systems]
        md += ["### SSIM summary", "", markdown_table(["system", *args.clips], table, 4), ""]
    return md, data


def _label(system: str) -> str:
    if system in METHODS:
        return f"ours: {system}" + (" (default)" if system == DEFAULT_METHOD else "")
    return {"vid.stab": "vid.stab (ffmpeg, defaults)", "vid.stab-optzoom0": "vid.stab (optzoom=0: no zoom)",
            "vid.stab-x264-defaults": "vid.stab, ffmpeg's own encoder defaults (x264 medium, CRF 23)",
            "deshake": "deshake (ffmpeg, defaults)",
            "opencv-recipe": "OpenCV flow recipe (r = 30)", "oracle": "oracle (true motion)",
            "input": "input (unstabilised)"}.get(system, system)


# ------------------------------------------------------------------------------------------------ main

def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", nargs="+", default=list(METHODS), metavar="METHOD",
                        help="our systems to run (default: all of stn_stab.systems.METHODS)")
    parser.add_argument("--clips", nargs="+", default=list(CLIPS), choices=list(CLIPS), help="quality clips")
    parser.add_argument("--durations", nargs="+", type=float, default=[10.0, 60.0],
                        help="speed clip lengths in seconds (10 60)")
    parser.add_argument("--long-methods", nargs="+", default=None, choices=list(METHODS), metavar="METHOD",
                        help="our systems on the durations longer than the shortest (default: --methods)")
    parser.add_argument("--speed-size", default="1280x720", help="speed clip size WxH (1280x720)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="speed: rounds over all systems; the median wall time is reported (3)")
    parser.add_argument("--no-tree-memory", dest="tree_memory", action="store_false",
                        help="speed: skip the extra, untimed run per system that measures the PSS of its processes")
    parser.add_argument("--quality-frames", type=int, default=None, help="cap the frames of each quality clip")
    parser.add_argument("--skip-speed", action="store_true")
    parser.add_argument("--skip-quality", action="store_true")
    parser.add_argument("--no-peers", action="store_true", help="only our systems (and oracle / input)")
    parser.add_argument("--peers", nargs="+", default=["vid.stab", "deshake", "opencv-recipe"],
                        choices=["vid.stab", "deshake", "opencv-recipe", "vid.stab-x264-defaults"],
                        help="the peers to run (vid.stab deshake opencv-recipe); vid.stab-x264-defaults, speed only: "
                             "vid.stab's output encoded with ffmpeg's libx264 defaults instead of every other output's")
    parser.add_argument("--threads", type=int, default=2, help="threads of every system (2)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the shakes (0)")
    parser.add_argument("--workdir", default=os.path.join(tempfile.gettempdir(), "stn_stab_bench_video"),
                        help="generated clips (speed clips are cached here) and outputs")
    parser.add_argument("--keep", action="store_true", help="keep the quality inputs and outputs")
    parser.add_argument("--out", default=os.path.join(RESULTS_DIR, "video.md"), help="markdown report")
    parser.add_argument("--opencv-recipe", nargs=2, metavar=("INPUT", "OUTPUT"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    args.workdir = os.path.abspath(args.workdir)  # the systems run in the repository's folder
    if args.quality_frames is not None and args.quality_frames < 3:
        parser.error("--quality-frames must be >= 3")
    return args


def main(argv: Optional[Sequence[str]] = None) -> None:
    args = parse_args(argv)
    warnings.filterwarnings("ignore", category=UserWarning)
    if args.opencv_recipe:  # the peer runs in its own process, timed like the others
        cv2.setNumThreads(int(os.environ.get("OMP_NUM_THREADS", "0")))
        opencv_recipe(*args.opencv_recipe)
        return
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    os.makedirs(args.workdir, exist_ok=True)
    peers = [] if args.no_peers else list(args.peers)
    info = machine_info(args.threads)
    version = subprocess.run([ffmpeg_exe(), "-version"], capture_output=True, text=True).stdout.split("\n")[0]
    version = version.split(" Copyright")[0]
    md = ["# Video benchmark: stn_stab vs vid.stab, deshake and the OpenCV recipe", "",
          f"Machine: {info['cpu']}, {info['cores']} cores; torch {info['torch']}, OpenCV {info['opencv']}, "
          f"{version}; {info['utc']}.", ""]
    data: Dict = {"machine": info, "ffmpeg": version, "args": {k: v for k, v in vars(args).items()
                                                                if k != "opencv_recipe"}}
    if not args.skip_speed:
        print("speed:", flush=True)
        part, data["speed"] = speed(args, peers + list(args.methods))
        md += part
    if not args.skip_quality:
        print("quality:", flush=True)
        # every quality output is encoded alike, so the peer with ffmpeg's own encoder defaults is for speed only
        peers_alike = [p for p in peers if p != "vid.stab-x264-defaults"]
        quality_peers = peers_alike[:1] + ["vid.stab-optzoom0"] + peers_alike[1:] if peers_alike else []
        part, data["quality"] = quality(args, ["input", "oracle", *quality_peers, *args.methods])
        md += part
    markdown = "\n".join(md)
    json_path = write_report(markdown, data, args.out)
    print("\n" + markdown)
    print(f"\nwrote {args.out} and {json_path}")


if __name__ == "__main__":
    main()
