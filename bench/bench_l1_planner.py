"""Planning time of the L1-optimal camera path planner (stn_stab.planning.l1_optimal) per frame.

Paths at 30 fps of 1 and 10 minutes: a hand-held camera (a random walk in every similarity parameter, jitter
on top, and a slow pan), at 640x360 with the default crop (0.1). Timed: ``plan_l1_optimal`` from the
frame-to-frame motion to the corrections (accumulation, projection, every window's programme, corrections),
wall clock and process CPU time (on a shared machine the CPU time is the steadier of the two). The peer in the
same run is ``plan_path_smoothing`` with homography-filter's Butterworth (the default system's planner).

With ``--quality`` it also solves the 1-minute path as one programme and reports the windowed solution's
objective relative to it (>= 1; how much the windows' limited look-ahead costs).

    PYTHONPATH=. python bench/bench_l1_planner.py [--minutes 1 10] [--repeats 1] [--quality] [--out FILE.md]

``--border VIDEO...`` instead counts the frames of stabilised videos that show a black border: an edge row or
column whose mean is below 4 / 255, or more than 8 edge pixels with every channel <= 4 / 255.
"""

import argparse
import os
import platform
import sys
import time
from typing import List, Sequence, Tuple

import numpy as np
import torch

from stn_stab.planning.camera_path import accumulate_path, homographies_from_path, path_from_homographies
from stn_stab.planning.l1_optimal import DEFAULT_WEIGHTS, l1_optimal_path, plan_l1_optimal
from stn_stab.planning.path_smoothing import end_pad_frames, plan_path_smoothing
from stn_stab.smoothing import build_smoother

FPS = 30.0
HEIGHT, WIDTH = 360, 640
CROP = 0.1


def hand_held_motion(num: int, seed: int = 0) -> torch.Tensor:
    """Frame-to-frame motion ``(num - 1, 3, 3)`` (float64) of a hand-held camera with a slow pan."""
    gen = torch.Generator().manual_seed(seed)
    scales = torch.tensor([0.01, 0.01, 4.0, 4.0], dtype=torch.float64)   # log scale, angle, x, y
    walk = torch.cumsum(0.05 * torch.randn(num, 4, generator=gen, dtype=torch.float64), dim=0)
    jitter = torch.randn(num, 4, generator=gen, dtype=torch.float64)
    path = (walk + jitter) * scales
    path[:, 2] += 0.5 * torch.arange(num, dtype=torch.float64)          # 15 px/s pan
    first_homo_cur = homographies_from_path(path - path[:1], "similarity", HEIGHT, WIDTH)
    return torch.linalg.solve(first_homo_cur[:-1], first_homo_cur[1:])


def timed(fn, *args, **kwargs) -> Tuple[float, float]:
    """``(wall s, process CPU s)`` of ``fn(*args, **kwargs)``."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn(*args, **kwargs)
    return time.perf_counter() - wall, time.process_time() - cpu


def objective(path: np.ndarray, model: str) -> float:
    """The programme's objective (without the tie-breaker) of a model path, in its units."""
    if model == "similarity":
        scale = np.exp(path[:, 0])
        half_diagonal = np.hypot((WIDTH - 1) / 2.0, (HEIGHT - 1) / 2.0)
        path = np.stack([half_diagonal * scale * np.cos(path[:, 1]), half_diagonal * scale * np.sin(path[:, 1]),
                         path[:, 2], path[:, 3]], axis=1)
    return float(sum(w * np.abs(np.diff(path, n=k, axis=0)).sum()
                     for k, w in zip((1, 2, 3), DEFAULT_WEIGHTS, strict=True)))


def run(minutes: Sequence[float], repeats: int, quality: bool) -> List[str]:
    smoother = build_smoother("butterworth", 60.0, FPS)
    warm_up = hand_held_motion(40)  # scipy.optimize's import and HiGHS's first call are not planning time
    for model in ("translation", "similarity"):
        plan_l1_optimal(warm_up, model, HEIGHT, WIDTH, CROP)
        plan_path_smoothing(warm_up, smoother, model, HEIGHT, WIDTH)
    lines = ["| path | model | frames | L1 wall ms/frame | L1 CPU ms/frame | peer wall ms/frame | target |",
             "|:---|:---|---:|---:|---:|---:|---:|"]
    notes: List[str] = []
    for length in minutes:
        num = int(round(length * 60 * FPS))
        motion = hand_held_motion(num)
        for model, target in (("translation", 2.0), ("similarity", 5.0)):
            runs = [timed(plan_l1_optimal, motion, model, HEIGHT, WIDTH, CROP) for _ in range(repeats)]
            wall, cpu = min(r[0] for r in runs), min(r[1] for r in runs)
            peer = min(timed(plan_path_smoothing, motion, smoother, model, HEIGHT, WIDTH,
                             end_pad=end_pad_frames(FPS))[0] for _ in range(repeats))
            lines.append(f"| {length:g} min | {model} | {num} | {wall / num * 1e3:.2f} | {cpu / num * 1e3:.2f} | "
                         f"{peer / num * 1e3:.3f} | <= {target:g} |")
            print(lines[-1], flush=True)
            if quality and length == min(minutes):
                path = path_from_homographies(accumulate_path(motion), model, HEIGHT, WIDTH)
                windows = l1_optimal_path(path, model, HEIGHT, WIDTH, CROP).numpy()
                start = time.perf_counter()
                whole = l1_optimal_path(path, model, HEIGHT, WIDTH, CROP, window=num + 10).numpy()
                whole_s = time.perf_counter() - start
                notes.append(f"- {length:g} min {model}: windowed objective / one programme's = "
                             f"{objective(windows, model) / objective(whole, model):.3f}; the camera's own "
                             f"{objective(path.numpy(), model) / objective(whole, model):.1f}; one programme "
                             f"took {whole_s:.1f} s ({whole_s / num * 1e3:.2f} ms/frame)")
                print(notes[-1], flush=True)
    return lines + [""] + notes


def black_border_frames(path: str) -> Tuple[int, List[int]]:
    """``(frames, indices of frames with a black border)`` of a video (the rule of the module docstring)."""
    import av

    bad: List[int] = []
    count = 0
    with av.open(path) as container:
        for index, frame in enumerate(container.decode(video=0)):
            image = frame.to_ndarray(format="rgb24").astype(np.float32)
            count += 1
            edges = (image[0], image[-1], image[:, 0], image[:, -1])
            darkest_line = min(float(line.mean()) for line in edges)
            black_pixels = sum(int((line.max(axis=-1) <= 4).sum()) for line in edges)
            if darkest_line < 4 or black_pixels > 8:
                bad.append(index)
    return count, bad


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, nargs="+", default=[1.0, 10.0])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--quality", action="store_true")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1)")
    parser.add_argument("--out", default=None, help="also write the table to this markdown file")
    parser.add_argument("--border", nargs="+", default=None, metavar="VIDEO",
                        help="only count the frames with a black border in these videos")
    args = parser.parse_args()
    if args.border:
        for path in args.border:
            count, bad = black_border_frames(path)
            print(f"{path}: {len(bad)} of {count} frames with a black border {bad}")
        return 0
    torch.set_num_threads(args.threads)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    header = [f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load average {load:.1f} "
              f"at the start; {WIDTH}x{HEIGHT}, crop {CROP}, {FPS:g} fps", ""]
    print(header[0], flush=True)
    lines = header + run(args.minutes, args.repeats, args.quality)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as handle:
            handle.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
