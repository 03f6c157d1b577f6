"""Speed and peak memory of scoring one method's output in ``stn-stab evaluate``: streaming vs whole tensors.

Each measurement runs in a fresh child process (``--child``), which reports its wall time, CPU time (user + system,
``resource.getrusage``) and peak RSS (``VmHWM``): what one ``score`` call of the runner costs. Measured:

1. **speed** on a clip of ``--speed-size`` / ``--speed-seconds`` (default 5 s of 720p at 30 fps): every metric but
   VMAF with :func:`stn_stab.evaluation.scoring.score_files` at the default working resolution, once as the clip's
   first method (the clip reference computed and cached in the same run) and once as any further method (the
   reference read from the cache); VMAF on its own line; today's whole-tensor path (decode all three videos,
   :func:`~stn_stab.evaluation.scoring.score_video` + ResPrev) as the peer, on the first ``--old-frames`` frames
   (and the streaming path on the same cut, so the two are compared like with like);
2. **memory** at ``--rss-size`` (1080p) for each of ``--rss-seconds``: peak RSS of the streaming scoring (first
   method), to show it stays flat with the clip's length.

The clips are synthesised here, fast: a stable pan over a procedural texture (``GT.mp4``), the same frames shaken
by a random small similarity per frame (``unstable.mp4``), and as the "method's output" the ground truth
border-cropped by 10 % (what our CLI's default crop leaves), all libx264 CRF 18. Or give ``--dataset`` (a
``make-dataset`` folder) to time its first clip instead of the synthetic speed clip.

    PYTHONPATH=. python bench/bench_evaluate.py [--speed-size 1280x720] [--speed-seconds 5] [--old-frames 30]
        [--rss-size 1920x1080] [--rss-seconds 5 20] [--threads 1] [--out bench/results/evaluate.md]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import machine_info, markdown_table, write_report  # noqa: E402

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _texture(height: int, width: int, seed: int) -> np.ndarray:
    """An ``(H, W, 3)`` uint8 texture with detail at several scales (corners and SIFT features everywhere)."""
    import cv2

    rng = np.random.default_rng(seed)
    image = np.zeros((height, width, 3), np.float32)
    for scale, weight in ((64, 1.0), (16, 0.6), (4, 0.35)):
        small = rng.random((height // scale + 2, width // scale + 2, 3)).astype(np.float32)
        image += weight * cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
    for _ in range(max(20, height * width // 20000)):  # filled shapes: sharp edges and corners
        centre = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        axes = (int(rng.integers(4, 40)), int(rng.integers(4, 40)))
        cv2.ellipse(image, centre, axes, float(rng.uniform(0, 180)), 0, 360, rng.random(3).tolist(), -1)
    image -= image.min()
    return (255 * image / image.max()).astype(np.uint8)


def synthesise_clip(folder: str, width: int, height: int, frames: int, fps: float = 30.0,
                    seed: int = 0) -> Tuple[str, str, str]:
    """Write ``GT.mp4``, ``unstable.mp4`` and ``output.mp4`` (the GT border-cropped by 10 %) into ``folder``."""
    import cv2
    import torch

    from stn_stab.io import VideoWriter
    from stn_stab.synthesis.crop import crop_size

    os.makedirs(folder, exist_ok=True)
    paths = [os.path.join(folder, name) for name in ("GT.mp4", "unstable.mp4", "output.mp4")]
    if all(os.path.isfile(p) for p in paths):
        return paths[0], paths[1], paths[2]
    canvas = _texture(height + 64, width + frames + 64, seed)
    rng = np.random.default_rng(seed + 1)
    crop_h, crop_w = crop_size(height, width, 0.1, True)
    top, left = (height - crop_h) // 2, (width - crop_w) // 2
    writers = [VideoWriter(paths[0], fps=fps, width=width, height=height, crf=18),
               VideoWriter(paths[1], fps=fps, width=width, height=height, crf=18),
               VideoWriter(paths[2], fps=fps, width=crop_w, height=crop_h, crf=18)]
    for writer in writers:
        writer.__enter__()
    try:
        for t in range(frames):
            gt = np.ascontiguousarray(canvas[32:32 + height, 32 + t:32 + t + width])  # a 1 px / frame pan
            angle, dx, dy = rng.normal(0, 0.5), rng.normal(0, 0.01 * width), rng.normal(0, 0.01 * height)
            shake = cv2.getRotationMatrix2D((width / 2, height / 2), angle, 1.02)
            shake[:, 2] += (dx, dy)
            unstable = cv2.warpAffine(gt, shake, (width, height), flags=cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_REFLECT)
            for writer, image in zip(writers, (gt, unstable, gt[top:top + crop_h, left:left + crop_w]), strict=True):
                writer.write(torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)[None])
    finally:
        for writer in writers:
            writer.__exit__(None, None, None)
    return paths[0], paths[1], paths[2]


def cut_clip(paths: Tuple[str, str, str], frames: int, folder: str) -> Tuple[str, str, str]:
    """The first ``frames`` frames of the three videos, re-encoded (CRF 18), for the whole-tensor peer."""
    from stn_stab.evaluation.runner import read_video, write_video
    from stn_stab.io import probe_video

    os.makedirs(folder, exist_ok=True)
    cut = tuple(os.path.join(folder, os.path.basename(p)) for p in paths)
    for source, target in zip(paths, cut, strict=True):
        if not os.path.isfile(target):
            write_video(target, read_video(source, max_frames=frames), probe_video(source).fps)
    return cut  # type: ignore[return-value]


def child(args: argparse.Namespace) -> None:
    """One measurement in this (fresh) process; prints one JSON line."""
    import cv2
    import torch

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    from stn_stab.evaluation.clip_reference import ScoringOptions, prepare_clip_reference
    from stn_stab.evaluation.scoring import score_files, score_video

    started_cpu = sum(resource.getrusage(resource.RUSAGE_SELF)[:2])
    started = time.perf_counter()
    result: Dict[str, Any] = {}
    if args.child == "old":
        from stn_stab.evaluation.runner import read_video
        from stn_stab.metrics.functional import resolution_preservation

        output, gt, unstable = (read_video(p) for p in (args.output, args.gt, args.unstable))
        num = min(output.shape[0], gt.shape[0])
        result = score_video(output[:num], gt[:num], unstable[:num])
        result["res_prev"] = float(resolution_preservation(output[:num], gt[:num]))
    elif args.child == "vmaf":
        from stn_stab.metrics.functional import vmaf

        result = {"vmaf": vmaf(args.output, args.gt, n_threads=args.threads)}
    else:
        options = ScoringOptions(decode_threads=args.threads)
        reference = None
        if args.cache:
            reference = prepare_clip_reference(args.gt, args.unstable, options, args.cache)
            result["reference_s"] = time.perf_counter() - started
        result.update(score_files(args.output, args.gt, args.unstable, options, reference))
    usage = resource.getrusage(resource.RUSAGE_SELF)
    print(json.dumps({"wall_s": time.perf_counter() - started, "cpu_s": usage.ru_utime + usage.ru_stime - started_cpu,
                      "peak_rss_mb": _peak_rss_mb(), "scores": result}))


def _peak_rss_mb() -> float:
    """This process's own peak resident memory (``VmHWM``). Not ``ru_maxrss``: Linux carries the parent's resident
    size at the fork into the child's ``ru_maxrss`` across ``exec``, so a big parent would show in every child."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def measure(kind: str, paths: Tuple[str, str, str], threads: int, cache: Optional[str] = None) -> Dict[str, Any]:
    """Run one child measurement and return its JSON."""
    command = [sys.executable, os.path.abspath(__file__), "--child", kind, "--gt", paths[0], "--unstable", paths[1],
               "--output", paths[2], "--threads", str(threads)]
    if cache is not None:
        command += ["--cache", cache]
    env = {**os.environ, "PYTHONPATH": REPO_ROOT, "OMP_NUM_THREADS": str(threads)}
    done = subprocess.run(command, capture_output=True, text=True, env=env, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"{kind} failed: {done.stderr[-2000:]}")
    measured = json.loads(done.stdout.strip().splitlines()[-1])
    measured["load_avg_1min"] = os.getloadavg()[0]
    return measured


def _frames(path: str) -> int:
    from stn_stab.io import probe_video

    return probe_video(path).num_frames


def speed_runs(args: argparse.Namespace, record: Any) -> None:
    """The speed rows: first / further method, VMAF alone, the whole-tensor peer on a cut."""
    width, height = (int(v) for v in args.speed_size.split("x"))
    if args.dataset:
        from stn_stab.data.dataset import load_dataset
        from stn_stab.synthesis.crop import border_crop

        video = load_dataset(args.dataset)[0]
        output = os.path.join(args.workdir, "dataset_output.mp4")
        if not os.path.isfile(output):
            from stn_stab.evaluation.runner import read_video, write_video

            write_video(output, border_crop(read_video(video.ground_truth_path), 0.1, True).contiguous(), video.fps)
        speed = (video.ground_truth_path, video.unstable_path, output)
        speed_name = f"{video.width}x{video.height} (make-dataset)"
    else:
        frames = int(round(args.speed_seconds * args.fps))
        speed = synthesise_clip(os.path.join(args.workdir, f"speed_{width}x{height}_{frames}"), width, height,
                                frames, args.fps)
        speed_name = f"{width}x{height} synthetic"
    num = _frames(speed[0])
    cache = tempfile.mkdtemp(prefix="cache-", dir=args.workdir)
    record("streaming, first method (reference computed)", speed_name, num, measure("new", speed, args.threads,
                                                                                  cache))
    record("streaming, further method (reference cached)", speed_name, num, measure("new", speed, args.threads,
                                                                                  cache))
    if args.no_reference_row:
        record("streaming, no reference (all on the way)", speed_name, num, measure("new", speed,
                                                                                 args.threads))
    record("VMAF alone (libvmaf)", speed_name, num, measure("vmaf", speed, args.threads))
    if args.old_frames:
        cut = cut_clip(speed, args.old_frames, os.path.join(args.workdir, f"cut_{args.old_frames}_{num}"))
        record("whole tensors (today's score_video + ResPrev)", speed_name, _frames(cut[0]),
               measure("old", cut, args.threads))
        record("streaming, no reference, same cut", speed_name, _frames(cut[0]), measure("new", cut, args.threads))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speed-size", default="1280x720")
    parser.add_argument("--speed-seconds", type=float, default=5.0)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--dataset", default=None, help="time the first clip of this make-dataset folder instead")
    parser.add_argument("--old-frames", type=int, default=30, help="frames of the whole-tensor peer (0: skip it)")
    parser.add_argument("--rss-size", default="1920x1080")
    parser.add_argument("--rss-seconds", type=float, nargs="*", default=[5.0, 20.0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--skip-speed", action="store_true", help="only the memory runs")
    parser.add_argument("--no-reference-row", action="store_true",
                        help="also time the streaming scoring without any clip reference")
    parser.add_argument("--workdir", default=os.path.join(tempfile.gettempdir(), "bench_evaluate"))
    parser.add_argument("--out", default=os.path.join(REPO_ROOT, "bench", "results", "evaluate.md"))
    parser.add_argument("--child", choices=["new", "old", "vmaf"], help=argparse.SUPPRESS)
    for name in ("--gt", "--unstable", "--output", "--cache"):
        parser.add_argument(name, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args)
        return

    rows: List[List[Any]] = []
    data: Dict[str, Any] = {"machine": machine_info(args.threads), "runs": []}

    def record(label: str, clip: str, frames: int, measured: Dict[str, Any]) -> None:
        rows.append([label, clip, frames, measured["wall_s"], measured["cpu_s"], measured["peak_rss_mb"],
                     measured["load_avg_1min"]])
        data["runs"].append({"label": label, "clip": clip, "frames": frames, **measured})
        print(f"{label:48s} {clip:22s} {frames:5d} frames  wall {measured['wall_s']:7.1f} s  cpu "
              f"{measured['cpu_s']:7.1f} s  peak RSS {measured['peak_rss_mb']:6.0f} MB  load "
              f"{measured['load_avg_1min']:.1f}", flush=True)

    if not args.skip_speed:
        speed_runs(args, record)

    width, height = (int(v) for v in args.rss_size.split("x"))
    for seconds in args.rss_seconds:
        frames = int(round(seconds * args.fps))
        clip = synthesise_clip(os.path.join(args.workdir, f"rss_{width}x{height}_{frames}"), width, height, frames,
                               args.fps)
        cache = tempfile.mkdtemp(prefix="cache-", dir=args.workdir)
        record("streaming, first method (reference computed)", f"{width}x{height} synthetic", frames,
               measure("new", clip, args.threads, cache))

    table = markdown_table(["run", "clip", "frames", "wall (s)", "CPU (s)", "peak RSS (MB)", "load (1 min)"], rows,
                           digits=1)
    command = "PYTHONPATH=. python bench/bench_evaluate.py " + " ".join(
        a for a in sys.argv[1:])
    markdown = (f"# Evaluation speed and memory\n\n```bash\n{command}\n```\n\n{table}\n\n"
                f"threads {args.threads}; CPU = user + system time of the child process\n")
    print(write_report(markdown, data, args.out))


if __name__ == "__main__":
    main()
