"""``python -m stn_stab demo``: render a shaky clip with known motion, stabilise it, score both.

Works on a fresh machine with nothing downloaded: the scene is procedural (``stn_stab.data.procedural``),
the shake follows Algorithm 1 (``stn_stab.data.synthetic_video``), and the clip carries a sine-tone audio
track so that audio passthrough is visible too.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from fractions import Fraction
from typing import TYPE_CHECKING, Dict, List, Optional, Tuple

from stn_stab.catalogue import DEFAULT_METHOD, METHODS
from stn_stab.cli import stabilize
from stn_stab.cli._command import EXIT_BAD_INPUT, EXIT_OK
from stn_stab.pipeline.options import MIN_SIZE, StabilizeOptions

if TYPE_CHECKING:
    import torch

# av, numpy, torch and the scene code are imported where they are used: `demo --help` loads none of them


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out-dir", default="demo", help="folder for shaky.mp4, stable.mp4, ground_truth.mp4")
    parser.add_argument("--frames", type=int, default=120, help="length of the demo clip (>= 2)")
    parser.add_argument("--size", default="480x360", help="WxH of the demo clip (each side >= 32)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--method", default=None, choices=list(METHODS),
                        help="stabilisation method (default: the CLI default)")
    parser.add_argument("--device", default="cpu", help="torch device of the stabiliser (cpu)")
    parser.add_argument("--batch-size", type=int, default=32, help="frames per batch (32)")
    parser.add_argument("--quiet", action="store_true")


def parse_size(text: str) -> Tuple[int, int]:
    """``"WxH"`` -> ``(width, height)``; raises ValueError unless both are integers >= 32."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ValueError(f"--size must be WxH, e.g. 480x360, got {text!r}")
    width, height = int(parts[0]), int(parts[1])
    if min(width, height) < MIN_SIZE:
        raise ValueError(f"--size {text}: each side must be >= {MIN_SIZE}")
    return width, height


def write_clip(path: str, frames: torch.Tensor, fps: int = 30, with_audio: bool = True) -> None:
    """Encode float frames ``(T, 3, H, W)`` as H.264 (+ a 440 Hz AAC tone) to ``path``, atomically.

    An odd height or width loses its last row or column (``yuv420p`` needs even sizes).
    """
    from stn_stab.io import AtomicOutputFile

    frames = frames[..., : frames.shape[-2] // 2 * 2, : frames.shape[-1] // 2 * 2]
    target = AtomicOutputFile(path)
    try:
        _encode(target.temp_path, frames, fps, with_audio)
        target.commit()
    finally:
        target.discard()


def _encode(path: str, frames: torch.Tensor, fps: int, with_audio: bool) -> None:
    import av
    import numpy as np
    import torch

    with av.open(path, "w", format="mp4") as container:
        stream = container.add_stream("libx264", rate=fps, options={"crf": "16", "preset": "veryfast"})
        stream.width, stream.height = frames.shape[-1], frames.shape[-2]
        stream.pix_fmt = "yuv420p"
        audio = container.add_stream("aac", rate=48000, layout="mono") if with_audio else None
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
                frame = av.AudioFrame.from_ndarray(tone[None, start:start + 1024], format="fltp", layout="mono")
                frame.sample_rate = 48000
                frame.pts = start
                frame.time_base = Fraction(1, 48000)
                for packet in audio.encode(frame):
                    container.mux(packet)
            for packet in audio.encode():
                container.mux(packet)


def scores(shaky_path: str, stable_path: str, ground_truth: torch.Tensor) -> Dict[str, Tuple[float, float]]:
    """``(shaky, stabilised)`` pairs on the clips' common centre crop.

    ``"ssim"``: video SSIM to the ground truth (it also counts any constant offset between the smoothed
    path and the true one); ``"itf"``: interframe transformation fidelity, the mean PSNR (dB) of consecutive
    frames, which needs no ground truth (higher = steadier).
    """
    # imported here: torchmetrics takes seconds to import, which every other command would pay too
    import torch

    from stn_stab.io import VideoReader
    from stn_stab.metrics.functional.no_reference import interframe_transformation_fidelity
    from stn_stab.metrics.functional.reference import center_crop_to_match, video_ssim

    result = torch.cat([b.frames for b in VideoReader(stable_path)], dim=0)
    shaky = torch.cat([b.frames for b in VideoReader(shaky_path)], dim=0)
    out_c, gt_c = center_crop_to_match(result, ground_truth)
    shaky_c, gt_c2 = center_crop_to_match(shaky, ground_truth)
    shaky_c, _ = center_crop_to_match(shaky_c, out_c)
    gt_c2, _ = center_crop_to_match(gt_c2, out_c)
    return {"ssim": (float(video_ssim(shaky_c, gt_c2)), float(video_ssim(out_c, gt_c))),
            "itf": (float(interframe_transformation_fidelity(shaky_c)),
                    float(interframe_transformation_fidelity(out_c)))}


def run(args: argparse.Namespace) -> int:
    """Make the demo clips, stabilise, print the SSIM line; returns the exit code (0, 2, or stabilize's)."""
    import av.error
    import torch

    from stn_stab.data.procedural import render_scene_video
    from stn_stab.data.synthetic_video import make_unsteady_video

    try:
        width, height = parse_size(args.size)
        if args.frames < 2:
            raise ValueError(f"--frames must be >= 2, got {args.frames}")
        os.makedirs(args.out_dir, exist_ok=True)
        gen = torch.Generator().manual_seed(args.seed)
        stable = render_scene_video(args.frames, height, width, gen)
        pair = make_unsteady_video(stable, gen, crop_ratio=0.0)
        shaky_path = os.path.join(args.out_dir, "shaky.mp4")
        out_path = os.path.join(args.out_dir, "stable.mp4")
        write_clip(shaky_path, pair.unstable)
        write_clip(os.path.join(args.out_dir, "ground_truth.mp4"), pair.ground_truth, with_audio=False)
    except (OSError, ValueError, av.error.FFmpegError) as err:
        print(f"stn-stab: error: {' '.join(str(err).split())}", file=sys.stderr)
        return EXIT_BAD_INPUT
    options = StabilizeOptions(method=args.method or DEFAULT_METHOD, device=args.device,
                               batch_size=args.batch_size, progress=not args.quiet,
                               overwrite=True)  # its own outputs in its folder: a re-run replaces them
    code = stabilize.run_options(shaky_path, out_path, options)
    if code != EXIT_OK:
        return code
    score = scores(shaky_path, out_path, pair.ground_truth)
    print(f"demo: SSIM to ground truth: shaky {score['ssim'][0]:.3f} -> stabilised {score['ssim'][1]:.3f}  "
          f"({out_path})")
    print(f"demo: interframe PSNR (ITF): shaky {score['itf'][0]:.2f} dB -> stabilised {score['itf'][1]:.2f} dB")
    return EXIT_OK


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="stn-stab demo", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
