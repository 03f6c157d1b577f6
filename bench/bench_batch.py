"""Many short clips: one ``stn-stab stabilize DIR -o OUT`` run against one run per clip and one vid.stab run per
clip.

``--clips`` clips of ``--frames`` frames at ``--size`` (a procedural scene with Algorithm 1's shake, H.264) are
made in a temporary folder. Each way is timed from its first process's start to its last process's exit, as a
user waits for it:

* ``ours, one run``: ``python -m stn_stab stabilize DIR -o OUT --quiet`` (torch and the network load once);
* ``ours, one run, --jobs 2``: the same with two worker processes;
* ``ours, a run per clip``: ``python -m stn_stab stabilize CLIP -o OUT --quiet``, once per clip;
* ``vid.stab, a run per clip``: FFmpeg's vidstabdetect then vidstabtransform per clip
  (:func:`stn_stab.evaluation.external.run_peer`, the evaluation's commands).

All use the CLI default system and every core (FFmpeg: ``-threads`` = the core count). Run::

    PYTHONPATH=. python bench/bench_batch.py [--clips 20] [--frames 120] [--size 160x130] [--jobs 2]
        [--out FILE.json]
"""

import argparse
import json
import os
import sys
import tempfile
import time

import torch

import stn_stab
from stn_stab.data.procedural import render_scene_video
from stn_stab.data.synthetic_video import make_unsteady_video
from stn_stab.evaluation.external import find_ffmpeg, run_peer
from stn_stab.evaluation.ours import thread_env
from stn_stab.evaluation.process import run_measured


def make_clips(folder: str, count: int, frames: int, width: int, height: int) -> list:
    paths = []
    for index in range(count):
        gen = torch.Generator().manual_seed(index)
        pair = make_unsteady_video(render_scene_video(frames, height, width, gen), gen, crop_ratio=0.0)
        path = os.path.join(folder, f"clip{index:02d}.mp4")
        stn_stab.write_video(path, pair.unstable, fps=30.0)
        paths.append(path)
    return paths


def ours(args: list, threads: int):
    stats = run_measured([sys.executable, "-m", "stn_stab", "stabilize", *args, "--quiet", "-y"],
                         env=thread_env(threads))
    if stats.returncode != 0:
        raise RuntimeError(f"stn-stab stabilize {' '.join(args)} failed: {stats.stderr[-2000:]}")
    return stats.wall_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=20)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--size", default="160x130", help="WxH")
    parser.add_argument("--jobs", type=int, default=2, help="also time one run with --jobs N (0: not)")
    parser.add_argument("--out", default=None, help="also write the results to this .json")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    threads = os.cpu_count() or 1
    ffmpeg = find_ffmpeg()
    results = {"clips": args.clips, "frames": args.frames, "size": args.size, "threads": threads,
               "cpu": os.uname().machine, "seconds": {}}
    with tempfile.TemporaryDirectory() as tmp:
        clips_dir = os.path.join(tmp, "clips")
        os.makedirs(clips_dir)
        clips = make_clips(clips_dir, args.clips, args.frames, width, height)
        seconds = results["seconds"]
        seconds["ours, one run"] = ours([clips_dir, "-o", os.path.join(tmp, "batch")], threads)
        print(f"ours, one run: {seconds['ours, one run']:.1f} s", flush=True)
        if args.jobs:
            seconds[f"ours, one run, --jobs {args.jobs}"] = ours(
                [clips_dir, "-o", os.path.join(tmp, "jobs"), "--jobs", str(args.jobs)], threads)
            print(f"ours, one run, --jobs {args.jobs}: {seconds[f'ours, one run, --jobs {args.jobs}']:.1f} s",
                  flush=True)
        start = time.perf_counter()
        for clip in clips:
            ours([clip, "-o", os.path.join(tmp, "single_" + os.path.basename(clip))], threads)
        seconds["ours, a run per clip"] = time.perf_counter() - start
        print(f"ours, a run per clip: {seconds['ours, a run per clip']:.1f} s", flush=True)
        if ffmpeg is not None:
            total = 0.0
            for clip in clips:
                stats = run_peer("vid.stab", ffmpeg, clip, os.path.join(tmp, "vidstab_" + os.path.basename(clip)),
                                 tmp, threads=threads)
                if stats.returncode != 0:
                    raise RuntimeError(f"vid.stab failed: {stats.stderr[-2000:]}")
                total += stats.wall_s
            seconds["vid.stab, a run per clip"] = total
    base = seconds["ours, one run"]
    print(f"{args.clips} clips of {args.frames} frames at {args.size}, {threads} cores")
    print("| way | total (s) | per clip (s) | / ours, one run |")
    print("|---|---:|---:|---:|")
    for name, value in seconds.items():
        print(f"| {name} | {value:.1f} | {value / args.clips:.2f} | {value / base:.2f} |")
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            json.dump(results, fh, indent=1)


if __name__ == "__main__":
    main()
