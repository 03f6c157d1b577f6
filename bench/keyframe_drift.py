"""Drift of the accumulated camera path with frame-to-frame against keyframe-anchored motion estimation.

For each clip of a ``stn-stab make-dataset`` dataset, estimates the motion of ``unstable.mp4`` with the shipped
estimator of ``--method`` at each ``--intervals`` value (1 = frame to frame), accumulates the camera path, and
reports how far its frame corners drift from the true path's (mean and max over the frames, in pixels), and the
SSIM against ground truth of the module's render in memory (no encoding, so not ``evaluate``'s numbers). The true
path is known for the procedural clips; for the real ones the stable video is taken as a still camera, which is
only roughly true (bikes follows its riders), so read their drift as motion plus error.

    PYTHONPATH=. python bench/keyframe_drift.py --dataset /tmp/stn_ds --intervals 1 5 10 15
"""

import argparse

import torch
from torchmetrics.functional.image import structural_similarity_index_measure

from stn_stab.data.dataset import load_dataset, read_params, unstable_motion
from stn_stab.evaluation.runner import read_video
from stn_stab.motion.estimator import MotionEstimator
from stn_stab.stabilizer import crop_offset
from stn_stab.systems import build_stabilizer, uses_full_frame


def corners(homo: torch.Tensor, height: int, width: int) -> torch.Tensor:
    points = torch.tensor([[0, 0, 1], [width, 0, 1], [width, height, 1], [0, height, 1]], dtype=homo.dtype).T
    mapped = homo @ points
    return mapped[:, :2] / mapped[:, 2:]


def accumulate(prev_homo_cur: torch.Tensor) -> torch.Tensor:
    """``(T, 3, 3)`` frame-to-frame motion (identity first) -> ``(T, 3, 3)`` path, frame t to frame 0."""
    path = [prev_homo_cur[0]]
    for step in prev_homo_cur[1:]:
        path.append(path[-1] @ step)
    return torch.stack(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--method", default="homography-filter")
    parser.add_argument("--intervals", type=int, nargs="+", default=[1, 5, 10, 15])
    args = parser.parse_args()
    print("| clip | category | K | drift mean (px) | drift max (px) | SSIM |\n|:---|:---|---:|---:|---:|---:|")
    for video in load_dataset(args.dataset):
        unstable = read_video(video.unstable_path)
        ground_truth = read_video(video.ground_truth_path)
        num, _, height, width = unstable.shape
        params = read_params(video)
        true_prev = params.prev_homo_cur
        if true_prev is None:  # a real clip: taken as a still camera
            still = torch.eye(3, dtype=torch.float64).expand(num - 1, 3, 3)
            true_prev = unstable_motion(params.shaky_homo_stable, still)
        true_path = accumulate(torch.cat([torch.eye(3, dtype=torch.float64)[None], true_prev.double()]))
        top, left, out_h, out_w = crop_offset(height, width, 0.1)
        reference = ground_truth[..., top:top + out_h, left:left + out_w]
        for interval in args.intervals:
            estimator = MotionEstimator.pretrained(full_frame=uses_full_frame(args.method), keyframe_interval=interval)
            module = build_stabilizer(args.method, estimator=estimator).eval()
            with torch.no_grad():
                motion, valid = module.estimate(unstable)
                rendered = module.render(unstable, module.plan(motion, valid, height, width))
            path = accumulate(motion[:, 0].double())
            drift = (corners(path, height, width) - corners(true_path, height, width)).norm(dim=1).mean(dim=1)
            ssim = float(structural_similarity_index_measure(rendered, reference, data_range=1.0))
            print(f"| {video.id} | {video.category} | {interval} | {drift.mean():.2f} | {drift.max():.2f} | "
                  f"{ssim:.4f} |", flush=True)


if __name__ == "__main__":
    main()
