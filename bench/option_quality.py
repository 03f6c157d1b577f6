"""Quality of our systems under each value of one ``stabilize`` option, on a dataset of shaky clips.

Runs ``python -m stn_stab stabilize`` on every clip of a dataset made by ``stn-stab make-dataset`` (each folder
with ``unstable.mp4`` and ``GT.mp4``), once per method and option value, and scores the output with
:func:`stn_stab.evaluation.scoring.score_video` (SSIM and feature displacement against the ground truth, as
``stn-stab evaluate`` does). For example:

    python bench/option_quality.py --dataset /tmp/stn_ds --option=--keyframe-interval --values 1 5 10 15
    python bench/option_quality.py --dataset /tmp/stn_ds --option=--lag-motion --values direct chained \\
        --methods translation-ewma homography-ma
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time

from stn_stab.evaluation.runner import read_video
from stn_stab.evaluation.scoring import score_video


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True, help="folder of clip folders (unstable.mp4, GT.mp4)")
    parser.add_argument("--option", required=True, help="a `stabilize` option, e.g. --keyframe-interval")
    parser.add_argument("--values", nargs="+", required=True, help="the values to compare")
    parser.add_argument("--methods", nargs="+", default=["homography-filter", "translation-filter"])
    args = parser.parse_args()
    clips = sorted(d for d in os.listdir(args.dataset) if os.path.isfile(os.path.join(args.dataset, d, "GT.mp4")))
    results = {}
    with tempfile.TemporaryDirectory() as scratch:
        for clip in clips:
            folder = os.path.join(args.dataset, clip)
            ground_truth = read_video(os.path.join(folder, "GT.mp4"))
            unstable = read_video(os.path.join(folder, "unstable.mp4"))
            for method in args.methods:
                for value in args.values:
                    output = os.path.join(scratch, f"{clip}_{method}_{value}.mp4")
                    start = time.perf_counter()
                    subprocess.run([sys.executable, "-m", "stn_stab", "stabilize", os.path.join(folder, "unstable.mp4"),
                                    "-o", output, "--method", method, args.option, value, "--quiet", "-y"], check=True)
                    wall = time.perf_counter() - start
                    scores = score_video(read_video(output), ground_truth, unstable)
                    results.setdefault((method, value), []).append((scores["ssim"], scores["dx"], scores["dy"], wall))
                    print(f"{clip} {method} {args.option} {value}: SSIM {scores['ssim']:.4f} "
                          f"D_f(x) {scores['dx']:.4f} D_f(y) {scores['dy']:.4f} wall {wall:.1f} s", flush=True)
    print(f"\n| system | {args.option} | SSIM | D_f(x) | D_f(y) | wall (s) |\n|:---|:---|---:|---:|---:|---:|")
    for (method, value), rows in results.items():
        means = [sum(row[i] for row in rows) / len(rows) for i in range(4)]
        print(f"| {method} | {value} | {means[0]:.3f} | {means[1]:.4f} | {means[2]:.4f} | {means[3]:.1f} |")


if __name__ == "__main__":
    main()
