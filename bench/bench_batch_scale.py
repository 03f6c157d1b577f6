"""Clips per minute of ``stn-stab batch`` with 1 and 2 processes, against shell loops of single-file runs.

A set of ``--clips`` shaky clips of ``--frames`` frames at ``--width`` x ``--height`` (a procedural scene, panning,
shaken with Algorithm 1's random shake, libx264 crf 18) is stabilised four ways, each from process start to the
last closed output, in rounds that take the systems in turn:

- ``loop stabilize``: ``python -m stn_stab stabilize IN -o OUT`` once per clip, one after the other (a shell loop);
- ``loop vid.stab``: ``ffmpeg`` vidstabdetect then vidstabtransform per clip, one after the other, every core
  (:func:`stn_stab.evaluation.external.run_peer`);
- ``batch 1 process``: ``python -m stn_stab batch CLIPS -o OUT --devices 1`` (one process, every core);
- ``batch 1 process, 1 thread``: the same with ``--torch-threads 1``;
- ``batch 2 processes``: ``--devices 2`` (DDP, gloo; Lightning gives each process cores / 2 torch threads).

Every batch run starts from an empty output folder (no manifest: nothing is skipped). The table reports the
median wall time over the rounds, clips per minute, the speed against the vid.stab loop, and for the batch runs
the files' own seconds from the manifest (summed over the files: the rest of the wall time is start-up).

Run::

    PYTHONPATH=. python bench/bench_batch_scale.py [--clips 8] [--frames 60] [--width 320] [--height 180]
        [--method translation-filter] [--rounds 2] [--out bench/results/batch_scale.md]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Callable, Dict, List, Optional, Sequence

import torch

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO_ROOT not in sys.path:
    sys.path.insert(0, REPO_ROOT)

from stn_stab.data.procedural import render_scene_video  # noqa: E402
from stn_stab.data.synthetic_video import make_unsteady_video  # noqa: E402
from stn_stab.evaluation.external import find_ffmpeg, run_peer  # noqa: E402
from stn_stab.io import VideoWriter  # noqa: E402

SYSTEMS = ("loop stabilize", "loop vid.stab", "batch 1 process", "batch 1 process, 1 thread", "batch 2 processes")


def make_clips(folder: str, count: int, frames: int, width: int, height: int, fps: int = 30) -> List[str]:
    """``count`` shaky clips (seeds 0...), each rendered 10 % larger and cropped by Algorithm 1's shake."""
    os.makedirs(folder, exist_ok=True)
    paths = []
    for seed in range(count):
        generator = torch.Generator().manual_seed(seed)
        big_w, big_h = round(width / 0.9 / 2) * 2, round(height / 0.9 / 2) * 2
        stable = render_scene_video(frames, big_h, big_w, generator, pan_px_per_frame=(1.0, 0.5))
        shaky = make_unsteady_video(stable, generator, crop_ratio=0.1).unstable
        shaky = torch.nn.functional.interpolate(shaky, size=(height, width), mode="bilinear", align_corners=False)
        path = os.path.join(folder, f"clip{seed:03d}.mp4")
        with VideoWriter(path, fps=fps, width=width, height=height, crf=18) as writer:
            writer.write(shaky.clamp(0, 1))
        paths.append(path)
    return paths


def env() -> Dict[str, str]:
    return dict(os.environ, PYTHONPATH=REPO_ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))


def run(cmd: Sequence[str]) -> None:
    done = subprocess.run(list(cmd), env=env(), cwd=REPO_ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}): {done.stderr[-2000:]}")


def timed(action: Callable[[], None]) -> float:
    start = time.perf_counter()
    action()
    return time.perf_counter() - start


def systems(clips: List[str], out: str, method: str, ffmpeg: Optional[str]) -> Dict[str, Callable[[], None]]:
    """Each system as a function that stabilises every clip into a fresh ``out`` folder."""
    def fresh() -> None:
        shutil.rmtree(out, ignore_errors=True)
        os.makedirs(out)

    def loop_stabilize() -> None:
        for clip in clips:
            run([sys.executable, "-m", "stn_stab", "stabilize", clip, "-o", os.path.join(out, os.path.basename(clip)),
                 "--method", method, "--quiet", "-y"])

    def loop_vidstab() -> None:
        for clip in clips:
            stats = run_peer("vid.stab", ffmpeg, clip, os.path.join(out, os.path.basename(clip)), out,
                             threads=os.cpu_count() or 1)
            if stats.returncode != 0:
                raise RuntimeError(f"vid.stab failed on {clip}: {stats.stderr[-2000:]}")

    def batch(devices: int, *extra: str) -> Callable[[], None]:
        return lambda: run([sys.executable, "-m", "stn_stab", "batch", *clips, "-o", out, "--method", method,
                            "--devices", str(devices), "--accelerator", "cpu", "--quiet", *extra])

    found: Dict[str, Callable[[], None]] = {"loop stabilize": loop_stabilize, "batch 1 process": batch(1),
                                            "batch 1 process, 1 thread": batch(1, "--torch-threads", "1"),
                                            "batch 2 processes": batch(2)}
    if ffmpeg is not None:
        found["loop vid.stab"] = loop_vidstab
    return {name: (lambda f=f: (fresh(), f())[1]) for name, f in found.items()}


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=8)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=180)
    parser.add_argument("--method", default="translation-filter")
    parser.add_argument("--rounds", type=int, default=2, help="rounds over the systems; the median is reported")
    parser.add_argument("--systems", nargs="+", default=list(SYSTEMS), choices=list(SYSTEMS))
    parser.add_argument("--out", default=None, help="also write the markdown table here")
    return parser.parse_args(argv)


def main(argv: Optional[Sequence[str]] = None) -> str:
    args = parse_args(argv)
    workdir = tempfile.mkdtemp(prefix="bench_batch_")
    try:
        clips = make_clips(os.path.join(workdir, "clips"), args.clips, args.frames, args.width, args.height)
        runs = systems(clips, os.path.join(workdir, "out"), args.method, find_ffmpeg())
        chosen = [name for name in args.systems if name in runs]
        walls: Dict[str, List[float]] = {name: [] for name in chosen}
        in_files: Dict[str, List[float]] = {name: [] for name in chosen}
        manifest = os.path.join(workdir, "out", "manifest.jsonl")
        for round_index in range(args.rounds):
            for name in chosen:
                walls[name].append(timed(runs[name]))
                if name.startswith("batch"):
                    rows = [json.loads(line) for line in open(manifest)]
                    if len(rows) != len(clips) or any(r["status"] != "done" for r in rows):
                        raise RuntimeError(f"{name}: not every clip done: {rows}")
                    in_files[name].append(sum(r["seconds"] for r in rows))
                print(f"round {round_index + 1}: {name}: {walls[name][-1]:.2f} s", flush=True)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    median = {name: statistics.median(values) for name, values in walls.items()}
    peer = median.get("loop vid.stab")
    lines = [f"{args.clips} clips of {args.frames} frames at {args.width}x{args.height}, {args.method}, "
             f"{os.cpu_count()} cores, median of {args.rounds} round(s)", "",
             "| system | wall s | clips / min | vs vid.stab loop | files' own s | rounds (s) |",
             "|:---|---:|---:|---:|---:|:---|"]
    for name in chosen:
        speed = f"{peer / median[name]:.2f}x" if peer else "-"
        rounds = ", ".join(f"{w:.1f}" for w in walls[name])
        own = f"{statistics.median(in_files[name]):.1f}" if in_files[name] else "-"
        lines.append(f"| {name} | {median[name]:.1f} | {args.clips / median[name] * 60:.1f} | {speed} | {own} | "
                     f"{rounds} |")
    table = "\n".join(lines)
    print(table)
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as handle:
            handle.write(table + "\n")
    return table


if __name__ == "__main__":
    main()
