"""Time of the motion pass at 720p for each IRLS loss, interleaved in one process (before / after a change).

Run::

    PYTHONPATH=. python bench/time_motion_loss.py [--frames 40] [--size 1280x720] [--repeats 3] [--threads 2]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from stn_stab.data.moving_objects import render_moving_objects_video
from stn_stab.motion.estimator import MotionEstimator


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--size", default="1280x720")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    width, height = (int(v) for v in args.size.lower().split("x"))
    frames = render_moving_objects_video(args.frames, height, width, torch.Generator().manual_seed(0)).frames
    variants = {f"{'full frame' if full else 'crop'}, {loss}": MotionEstimator.pretrained(full_frame=full, loss=loss)
                for full in (False, True) for loss in ("huber", "geman_mcclure")}
    times = {name: [] for name in variants}
    with torch.inference_mode():
        for estimator in variants.values():
            estimator(frames[:4])  # warm-up
        for _ in range(args.repeats):
            for name, estimator in variants.items():  # interleaved: load changes hit every variant alike
                tic = time.perf_counter()
                estimator(frames)
                times[name].append(1000.0 * (time.perf_counter() - tic) / args.frames)
    for name, values in times.items():
        print(f"{name}: median {statistics.median(values):.1f} ms/frame (runs: "
              f"{', '.join(f'{v:.1f}' for v in values)})")


if __name__ == "__main__":
    main()
