"""The work of ``stn-stab stabilize`` (:mod:`stn_stab.cli.stabilize`): probe, the motion pass, the plan, the render
pass, and the side outputs."""

import argparse
import contextlib
import csv
import json
import math
import os
import sys
import warnings
from fractions import Fraction
from typing import Iterable, Iterator, List, Optional, Tuple, Union

import torch
from torch import Tensor
from tqdm import tqdm

from stn_stab.cli._command import one_line
from stn_stab.cli.stabilize import MIN_SIZE, StabilizeError, check_args, frame_cache_bytes
from stn_stab.io import AtomicOutputFile, FrameBatch, VideoReader, VideoWriter, check_output_path, probe_video
from stn_stab.io.errors import OutputPathError
from stn_stab.io.paths import check_writable_file, same_file
from stn_stab.io.prefetch import prefetch
from stn_stab.io.probe import ColorTags, VideoInfo, require_frames
from stn_stab.motion.estimator import MotionEstimator
from stn_stab.motion.localization import fold_batch_norms
from stn_stab.motion_input import (
    MOTION_BATCH_FRAMES,
    MotionInput,
    ProcessMotionInput,
    motion_decoder,
    renders_packed_i420,
)
from stn_stab.planning import PathSmoothingPlanner
from stn_stab.planning.camera_path import accumulate_path, path_from_homographies
from stn_stab.stabilizer import StabilizerModule, describe
from stn_stab.streaming import estimate_stream, render_stream
from stn_stab.systems import build_stabilizer, uses_full_frame

FALLBACK_FPS = 30.0  # for files that state no usable frame rate (the timestamps are kept anyway)


def _check_side_output(flag: str, path: Optional[str], args: argparse.Namespace) -> None:
    """A ``--transforms`` / ``--plot`` file must be writable and must not be the input or the output."""
    if path is None:
        return
    for other, name in ((args.input, "the input"), (args.output, "the output video")):
        if same_file(path, other):
            raise StabilizeError(f"{flag} {path}: is {name}; choose another name")
    try:
        check_writable_file(path)
    except OutputPathError as err:
        raise StabilizeError(f"{flag} {err}") from None


def _device(name: str) -> torch.device:
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise StabilizeError(f"--device {name}: not a device; use cpu or cuda[:N]") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise StabilizeError(f"--device {name}: CUDA is not available on this machine")
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        raise StabilizeError(f"--device {name}: only {torch.cuda.device_count()} CUDA device(s)")
    if device.type not in ("cpu", "cuda"):
        raise StabilizeError(f"--device {name}: use cpu or cuda[:N]")
    return device


def _pyplot():
    """matplotlib's pyplot on the file-only Agg backend (fails early, before any work, when missing)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise StabilizeError("--plot needs matplotlib: pip install 'stn_stab[plot]'") from None
    return plt


def _load_estimator(args: argparse.Namespace) -> MotionEstimator:
    where = args.weights if args.weights is not None else "the shipped weights"
    try:
        full_frame = uses_full_frame(args.method) if args.full_frame == "auto" else args.full_frame == "on"
        estimator = MotionEstimator.pretrained(refine_iterations=args.refine, weights=args.weights,
                                               full_frame=full_frame, keyframe_interval=args.keyframe_interval)
        fold_batch_norms(estimator.localization, inplace=True)  # inference only here
        return estimator
    except (FileNotFoundError, ValueError) as err:  # no file, or another format
        raise StabilizeError(f"--weights: {one_line(err)}") from None
    except Exception as err:  # torch.load's unpickling errors, a different architecture...
        raise StabilizeError(f"cannot load {where}: not a stn_stab localisation checkpoint "
                             f"({type(err).__name__})") from None


def _usable_fps(fps: float) -> float:
    if math.isfinite(fps) and 0.0 < fps <= 1000.0:
        return fps
    warnings.warn(f"the input states no usable frame rate ({fps:g}); assuming {FALLBACK_FPS:g} fps for the "
                  "filters (the timestamps are kept)", RuntimeWarning, stacklevel=2)
    return FALLBACK_FPS


def strictly_increasing(pts: List[int]) -> Tuple[List[int], int]:
    """Timestamps made strictly increasing (a repeated or backward stamp becomes previous + 1).

    Returns:
        The fixed timestamps and how many were changed (the encoder rejects non-increasing ones).
    """
    fixed: List[int] = []
    changed = 0
    for stamp in pts:
        if fixed and stamp <= fixed[-1]:
            stamp = fixed[-1] + 1
            changed += 1
        fixed.append(int(stamp))
    return fixed, changed


def _identity_where_non_finite(homographies: Tensor) -> Tuple[Tensor, int]:
    """Replace non-finite 3x3 matrices ``(T, 3, 3)`` by the identity; returns them and how many."""
    bad = ~torch.isfinite(homographies).flatten(1).all(dim=1)
    eye = torch.eye(3, dtype=homographies.dtype, device=homographies.device).expand_as(homographies)
    return torch.where(bad[:, None, None], eye, homographies), int(bad.sum())


def camera_paths(past_homo_cur: Tensor, corrections: Tensor, height: int, width: int) -> Tuple[Tensor, Tensor]:
    """Raw and smoothed camera paths ``(T, 4)``: ``(log scale, angle (rad), x (px), y (px))`` of frame 0 -> t.

    Args:
        past_homo_cur: ``(T, L, 3, 3)`` lagged motion whose first lag is 1 (true of every planner).
        corrections: ``(T, 3, 3)`` ``stable_homo_cur``.
        height: frame height in pixels.
        width: frame width in pixels.
    """
    first_homo_cur = accumulate_path(past_homo_cur[1:, 0].double().cpu())
    first_homo_stable = first_homo_cur @ torch.linalg.inv(corrections.double().cpu())
    raw = path_from_homographies(first_homo_cur, "similarity", height, width)
    smooth = path_from_homographies(first_homo_stable, "similarity", height, width)
    return raw, smooth


def write_transforms(path: str, corrections: Tensor, raw_path: Tensor, smooth_path: Tensor, pts: List[int],
                     time_base: Fraction) -> None:
    """Write the per-frame corrections and camera paths to ``path`` (``.json`` or ``.csv``), one entry per frame.

    Args:
        path: the file to write (its extension picks the format).
        corrections: ``(T, 3, 3)`` pixel homographies mapping input frame ``t`` to output frame ``t``, before
            the border crop.
        raw_path: ``(T, 4)`` the camera path of the input (:func:`camera_paths`).
        smooth_path: ``(T, 4)`` the smoothed camera path of the output.
        pts: the ``T`` timestamps, in ``time_base`` units.
        time_base: unit of ``pts`` in seconds.
    """
    def number(value: Tensor) -> Optional[float]:  # JSON has no NaN: a (never expected) one becomes null
        value = float(value)
        return round(value, 9) if math.isfinite(value) else None

    rows = []
    for t in range(corrections.shape[0]):
        rows.append({
            "frame": t, "pts": int(pts[t]), "time_s": round(float(pts[t] * time_base), 6),
            "correction": [number(v) for v in corrections[t].reshape(-1)],
            "raw_x": number(raw_path[t, 2]), "raw_y": number(raw_path[t, 3]), "raw_angle": number(raw_path[t, 1]),
            "smooth_x": number(smooth_path[t, 2]), "smooth_y": number(smooth_path[t, 3]),
            "smooth_angle": number(smooth_path[t, 1]),
        })
    path_keys = ("raw_x", "raw_y", "raw_angle", "smooth_x", "smooth_y", "smooth_angle")
    if path.lower().endswith(".json"):
        with open(path, "w") as fh:
            json.dump({"convention": "correction: row-major 3x3 homography mapping input-frame pixels to "
                                     "output-frame pixels (before the border crop); path: x, y in px, angle in "
                                     "rad, of frame t relative to frame 0",
                       "time_base": str(time_base), "num_frames": len(rows), "frames": rows},
                      fh, indent=1, allow_nan=False)
        return
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["frame", "pts", "time_s"] + [f"h{i}{j}" for i in range(1, 4) for j in range(1, 4)]
                        + list(path_keys))
        for r in rows:
            writer.writerow([r["frame"], r["pts"], r["time_s"]] + r["correction"] + [r[k] for k in path_keys])


def write_plot(path: str, raw_path: Tensor, smooth_path: Tensor, time_s: List[float]) -> None:
    """Camera path plot (PNG): raw vs smoothed x, y and rotation against time."""
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    try:
        for ax, col, label in zip(axes, (2, 3, 1), ("x (px)", "y (px)", "rotation (deg)"), strict=True):
            scale = 180.0 / math.pi if col == 1 else 1.0
            ax.plot(time_s, (raw_path[:, col] * scale).tolist(), label="raw", lw=1)
            ax.plot(time_s, (smooth_path[:, col] * scale).tolist(), label="smoothed", lw=1.5)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[0].legend()
        axes[0].set_title("camera path")
        axes[-1].set_xlabel("time (s)")
        fig.tight_layout()
        fig.savefig(path, dpi=100, format="png")
    finally:
        plt.close(fig)


def planar_color(info: VideoInfo) -> Optional[ColorTags]:
    """The colour tags the planar (YUV) render path stores: the input's, when the input is YUV.

    Its planes reach the encoder unconverted, so matrix, primaries, transfer and range stay the input's. Other
    sources (RGB, grey, palette) are converted to limited-range YUV by FFmpeg and stay untagged.
    """
    if info.color is None or not info.pix_fmt.startswith(("yuv", "nv")):
        return None
    return info.color


def _frames_of(batches: Iterable[FrameBatch], pts: Optional[List[int]] = None) -> Iterator[Tensor]:
    for batch in batches:
        if pts is not None:
            pts.extend(batch.pts)
        yield batch.frames


@contextlib.contextmanager
def _torch_threads(num: Optional[int]) -> Iterator[None]:
    """Run the block with ``num`` torch intra-op threads (``None``: unchanged), then restore the count."""
    before = torch.get_num_threads()
    if num is not None:
        torch.set_num_threads(num)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _cores_after_decoding(batches: Iterable[FrameBatch], motion_input: Union[MotionInput, ProcessMotionInput],
                          device: torch.device) -> Iterator[FrameBatch]:
    # on the CPU, torch leaves the decoder a core while it decodes, and takes every core once it has finished
    # (a 10 s clip is decoded while torch loads: 0.6 s instead of 0.9 s for the translation estimator's work)
    every = torch.get_num_threads()
    with _torch_threads(max(1, every - 1) if device.type == "cpu" else None):
        for batch in batches:
            if device.type == "cpu" and motion_input.decoded_all and torch.get_num_threads() != every:
                torch.set_num_threads(every)
            yield batch


def _progress(total: int, desc: str, show: bool) -> tqdm:
    # leave=False: a finished or failed pass clears its bar, so an error stays the only line shown
    return tqdm(total=total, desc=desc, unit="frame", disable=not show, leave=False, file=sys.stderr,
                dynamic_ncols=True)


def stabilize_file(args: argparse.Namespace,
                   motion_input: Optional[Union[MotionInput, ProcessMotionInput]] = None) -> dict:
    """Stabilise ``args.input`` into ``args.output`` (the namespace of
    :func:`stn_stab.cli.stabilize.add_arguments`).

    Args:
        args: the parsed arguments.
        motion_input: the motion pass's frames, when their decoding was started already
            (:meth:`MotionInput.start`); used if it reads ``args.input`` as the motion pass does, and closed.
            Its frame cache (``--frame-cache-mb`` when the command line started it) is used as it is.

    Returns:
        A summary dict (frames, sizes, system, audio, replaced estimates, `locked_view`: whether the still-camera
        lock was used, and `frames_reused`: how many of the last frames the render pass took from the motion
        pass's frame cache, `--frame-cache-mb`, instead of decoding them again).

    Raises:
        StabilizeError, VideoError, OSError: bad arguments or input, an unusable output path; nothing has
            been written then. Non-finite motion is not an error: it becomes no motion, with a warning.
    """
    check_args(args)
    device = _device(args.device)
    if motion_input is not None and motion_input.decoder.config.path == os.fspath(args.input):
        info = require_frames(motion_input.decoder.info, 2)  # probed when its decoding started: not again
    else:
        info = probe_video(args.input, min_frames=2)
    if info.width < MIN_SIZE or info.height < MIN_SIZE:
        raise StabilizeError(f"{args.input}: frames too small ({info.width}x{info.height}); "
                             f"need at least {MIN_SIZE}x{MIN_SIZE}")
    check_output_path(args.input, args.output)
    _check_side_output("--transforms", args.transforms, args)
    _check_side_output("--plot", args.plot, args)
    if args.plot:
        _pyplot()
    fps = _usable_fps(info.fps)
    estimator = _load_estimator(args)
    try:
        auto_filter = args.filter_name == "auto"
        module: StabilizerModule = build_stabilizer(args.method, None if auto_filter else args.filter_name,
                                                    args.level, fps=fps,
                                                    estimator=estimator, crop_ratio=args.crop,
                                                    lag_motion=args.lag_motion, still_camera=args.still_camera)
        out_h, out_w = module.output_size(info.height, info.width)
    except ValueError as err:
        raise StabilizeError(one_line(err)) from None
    module = module.to(device).eval()
    show = not args.quiet

    # pass 1: motion
    pts: List[int] = []
    # the motion pass needs only luma: the stored plane as it is (the network standardises each image, so the
    # range does not matter), shrunk by an integer factor in C (the estimator works at 120 px of height). One
    # core decodes (FFmpeg single-threaded, in a thread of its own), the others estimate: 1.2 s for 300 720p
    # frames on 2 cores (translation estimator), against 1.7 s decoding and estimating in turn with both on
    # every core, where FFmpeg's and torch's threads only competed.
    decoder = motion_decoder(args.input, info)
    if motion_input is None or motion_input.decoder.config != decoder.config:
        if motion_input is not None:
            motion_input.close()
        motion_input = MotionInput(decoder, cache_bytes=frame_cache_bytes(args))
    with motion_input, _progress(info.num_frames, "1/2 motion", show) as bar:
        shrink = decoder.config.shrink
        reader = VideoReader(args.input, device=device, batch_size=max(args.batch_size, MOTION_BATCH_FRAMES),
                             pixel_format="luma", shrink=shrink, decode_threads=decoder.config.decode_threads,
                             info=info)
        batches = _cores_after_decoding(reader.batches_from(motion_input.frames), motion_input, device)
        motion = estimate_stream(_frames_of(batches, pts), estimator, module.lags(), on_batch=bar.update,
                                 shrink=shrink)
    # the last frames the motion pass decoded, as many as fitted the cache: the render pass converts them
    decoded = motion_input.decoded_frames()
    num_frames = motion.past_homo_cur.shape[0]
    if num_frames < 2:
        raise StabilizeError(f"{args.input}: only {num_frames} decodable frame(s); need at least 2")
    pts, num_retimed = strictly_increasing(pts)
    if num_retimed:
        warnings.warn(f"{num_retimed} repeated or decreasing timestamp(s) moved forward by one tick",
                      RuntimeWarning, stacklevel=1)
    if motion.num_replaced:
        num_pairs = int(motion.valid.sum())
        warnings.warn(f"{motion.num_replaced} of {num_pairs} motion estimate(s) were non-finite or degenerate; "
                      "used no motion (identity) for those frame pairs", RuntimeWarning, stacklevel=1)

    if auto_filter:  # the filter systems all use lag 1 only, so the motion pass did not depend on the choice
        from stn_stab.selection.auto_select import choose_filter  # not needed (nor imported) otherwise

        choice = choose_filter(motion.past_homo_cur[1:, 0].double().cpu(), args.method, info.height, info.width,
                               fps, args.crop)
        module = build_stabilizer(args.method, choice.filter_name, choice.level, fps=fps, estimator=estimator,
                                  crop_ratio=args.crop, still_camera=args.still_camera).to(device).eval()
        chosen_filter = f"{choice.filter_name} {choice.level:g}"
    else:
        chosen_filter = None

    # plan: the whole path is small (T x L x 3 x 3)
    with torch.no_grad():
        corrections = module.plan(motion.past_homo_cur, motion.valid, info.height, info.width)
        locked_view = isinstance(module.planner, PathSmoothingPlanner) and module.planner.locks_view(
            motion.past_homo_cur, info.height, info.width)
    corrections, num_bad = _identity_where_non_finite(corrections)
    if num_bad:
        warnings.warn(f"{num_bad} planned correction(s) were non-finite; those frames are left uncorrected",
                      RuntimeWarning, stacklevel=1)

    # side outputs go to temporary files now, and are renamed together with the video at the end
    side_files: List[AtomicOutputFile] = []
    try:
        if args.transforms or args.plot:
            raw, smooth = camera_paths(motion.past_homo_cur, corrections, info.height, info.width)
            if args.transforms:
                side_files.append(AtomicOutputFile(args.transforms))
                write_transforms(side_files[-1].temp_path, corrections.cpu(), raw, smooth, pts, info.time_base)
            if args.plot:
                side_files.append(AtomicOutputFile(args.plot))
                write_plot(side_files[-1].temp_path, raw, smooth, [float(p * info.time_base) for p in pts])

        # pass 2: render and encode
        with _progress(num_frames, "2/2 render", show) as bar:
            planar = device.type == "cpu" and renders_packed_i420(info)
            if planar:
                # the decoded YUV planes are moved as they are and encoded as they are: no colour conversions
                reader = VideoReader(args.input, batch_size=args.batch_size, dtype=torch.uint8,
                                     pixel_format="yuv420p", info=info)
            else:
                # whole-pixel shifts (and, on the CPU, OpenCV's warp) work on uint8: no float copies of the frames
                dtype = torch.uint8 if module.synthesis == "translate" or device.type == "cpu" else torch.float32
                # a float warp batch holds frames, sampling grid and output at once: half the batch bounds memory
                render_batch = args.batch_size if dtype == torch.uint8 else max(1, args.batch_size // 2)
                reader = VideoReader(args.input, device=device, batch_size=render_batch, dtype=dtype, info=info)
            if decoded is not None and not decoded.can_replay(reader.decoder):
                decoded = None  # kept as packed I420 (a process's), and this pass reads RGB
            frames_reused = len(decoded) if decoded is not None else 0
            color = planar_color(info) if planar else None
            with VideoWriter(args.output, fps=info.fps_fraction if fps == info.fps else fps, width=out_w,
                             height=out_h, crf=args.crf, time_base=info.time_base, rotation=info.rotation or None,
                             audio_from=args.input if info.has_audio else None, color=color,
                             sample_aspect_ratio=info.sample_aspect_ratio) as writer:
                write = writer.write_yuv420 if planar else writer.write
                black = 0 if color is not None and color.full_range else 16
                start = 0
                # the frames the motion pass kept are converted, only those before them decoded again
                source = reader if decoded is None else reader.batches_from(decoded.replay(reader.decoder))
                # the next batches are decoded (or converted) in a thread while this one is rendered and encoded
                frames = _frames_of(prefetch(source, depth=2))
                for rendered in render_stream(frames, module, corrections, black_level=black):
                    write(rendered.cpu(), pts=pts[start:start + rendered.shape[0]])
                    start += rendered.shape[0]
                    bar.update(rendered.shape[0])
        for side in side_files:
            side.commit()
    finally:
        for side in side_files:
            side.discard()  # a no-op once committed
    return {"frames": num_frames, "size_in": (info.width, info.height), "size_out": (out_w, out_h),
            "system": describe(module) + (f", filter {chosen_filter} (auto)" if chosen_filter else ""),
            "filter": chosen_filter, "audio": writer.has_audio, "replaced": motion.num_replaced,
            "frames_reused": frames_reused, "locked_view": locked_view}


