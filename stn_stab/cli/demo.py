"""``python -m stn_stab demo``: render a shaky clip with known motion, stabilise it, score both.

Works on a fresh machine with nothing downloaded: the scene is procedural (``stn_stab.data.procedural``),
the shake follows Algorithm 1 (``stn_stab.data.synthetic_video``), and the clip carries a sine-tone audio
track so that audio passthrough is visible too.
"""

import argparse
import math
import os
import sys
from fractions import Fraction
from typing import List, Optional

import av
import numpy as np
import torch

from stn_stab.cli import stabilize
from stn_stab.data.procedural import render_scene_video
from stn_stab.data.synthetic_video import make_unsteady_video
from stn_stab.io import VideoReader
from stn_stab.metrics.functional.reference import center_crop_to_match, video_ssim


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out-dir", default="demo", help="folder for shaky.mp4, stable.mp4, ground_truth.mp4")
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--size", default="480x360", help="WxH of the demo clip")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--method", default=None, help="stabilisation method (default: the CLI default)")
    parser.add_argument("--quiet", action="store_true")


def write_clip(path: str, frames: torch.Tensor, fps: int = 30, with_audio: bool = True) -> None:
    """Encode float frames ``(T, 3, H, W)`` as H.264 (+ a 440 Hz AAC tone) to ``path``."""
    with av.open(path, "w") as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.width, stream.height = frames.shape[-1], frames.shape[-2]
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": "16", "preset": "veryfast"}
        audio = container.add_stream("aac", rate=48000) if with_audio else None
        if audio is not None:
            audio.layout = "mono"
        data = (frames.clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).numpy()
        for image in data:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
        if audio is not None:
            samples = int(48000 * frames.shape[0] / fps)
            tone = (0.2 * np.sin(2 * math.pi * 440 * np.arange(samples) / 48000)).astype(np.float32)
            for start in range(0, samples, 1024):
                chunk = tone[start:start + 1024][None]
                frame = av.AudioFrame.from_ndarray(chunk, format="fltp", layout="mono")
                frame.sample_rate = 48000
                frame.pts = start
                frame.time_base = Fraction(1, 48000)
                for packet in audio.encode(frame):
                    container.mux(packet)
            for packet in audio.encode():
                container.mux(packet)


def run(args: argparse.Namespace) -> int:
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        print(f"stn-stab: error: --size must be WxH, got {args.size!r}", file=sys.stderr)
        return 2
    os.makedirs(args.out_dir, exist_ok=True)
    gen = torch.Generator().manual_seed(args.seed)
    stable = render_scene_video(args.frames, height, width, gen)
    pair = make_unsteady_video(stable, gen, crop_ratio=0.0)
    shaky_path = os.path.join(args.out_dir, "shaky.mp4")
    out_path = os.path.join(args.out_dir, "stable.mp4")
    write_clip(shaky_path, pair.unstable)
    write_clip(os.path.join(args.out_dir, "ground_truth.mp4"), pair.ground_truth, with_audio=False)
    argv = [shaky_path, "-o", out_path] + (["--method", args.method] if args.method else [])
    argv += ["--quiet"] if args.quiet else []
    parser = argparse.ArgumentParser()
    stabilize.add_arguments(parser)
    code = stabilize.run(parser.parse_args(argv))
    if code != 0:
        return code
    result = torch.cat([b.frames for b in VideoReader(out_path)], dim=0)
    shaky = torch.cat([b.frames for b in VideoReader(shaky_path)], dim=0)
    out_c, gt_c = center_crop_to_match(result, pair.ground_truth)
    shaky_c, gt_c2 = center_crop_to_match(shaky, pair.ground_truth)
    shaky_c, _ = center_crop_to_match(shaky_c, out_c)
    gt_c2, _ = center_crop_to_match(gt_c2, out_c)
    print(f"demo: SSIM to ground truth: shaky {video_ssim(shaky_c, gt_c2).item():.3f} -> stabilised "
          f"{video_ssim(out_c, gt_c).item():.3f}  ({out_path})")
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="stn-stab demo", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
