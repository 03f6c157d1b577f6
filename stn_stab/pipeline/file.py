"""The two-pass file pipeline: probe, the motion pass, the plan, the render pass, and the side outputs.

Two streaming passes over the file (motion, then rendering) with the small camera path planned in between, so
memory does not grow with the video's length. Audio, frame count, timestamps (variable frame rate too) and
rotation metadata are kept. Every output (the video, the transforms, the plot) is written to a temporary file
and renamed only when the whole run succeeded: a failure never leaves a partial file nor touches an existing
one, and the input is only ever opened for reading.
"""

import contextlib
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Dict, Iterable, Iterator, List, NamedTuple, Optional, Tuple, Union

import torch
from torch import Tensor
from tqdm import tqdm

from stn_stab.io import AtomicOutputFile, FrameBatch, VideoReader, VideoWriter, check_output_path, probe_video
from stn_stab.io.decoding import Alignment, DecodeReport, align_to_pts
from stn_stab.io.errors import OutputExistsError, OutputPathError
from stn_stab.io.formats import FormatLossWarning, output_pixel_format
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
from stn_stab.pipeline.errors import StabilizeError, one_line
from stn_stab.pipeline.options import MIN_SIZE, StabilizeOptions, frame_cache_bytes
from stn_stab.pipeline.side_outputs import camera_paths, pyplot, write_plot, write_transforms
from stn_stab.planning import PathSmoothingPlanner
from stn_stab.stabilizer import StabilizerModule, describe
from stn_stab.streaming import StreamedMotion, estimate_stream, render_stream
from stn_stab.systems import build_stabilizer

__all__ = ["StabilizeReport", "exists_error", "planar_color", "run_stabilize", "stabilize_file", "strictly_increasing"]

FALLBACK_FPS = 30.0  # for files that state no usable frame rate (the timestamps are kept anyway)
AnyMotionInput = Union[MotionInput, ProcessMotionInput]
#: estimators already loaded, by what loading them depends on: a run over many files loads each once
EstimatorCache = Dict[Tuple[Any, ...], MotionEstimator]


@dataclass
class StabilizeReport:
    """What one file's run did.

    Attributes:
        input: the input file.
        output: the output file (written only when :attr:`ok`).
        frames: frames written.
        size_in: ``(width, height)`` of the input.
        size_out: ``(width, height)`` of the output, after the border crop.
        crop: the border crop ratio used.
        system: the system, described (:func:`stn_stab.stabilizer.describe`; the filter chosen by ``"auto"``).
        filter: the filter and level ``"auto"`` chose (``None`` otherwise).
        audio: whether the output kept an audio track.
        replaced: motion estimates that were non-finite or degenerate and became no motion.
        frames_reused: the last frames the render pass took from the motion pass's cache, not decoded again.
        locked_view: whether the still-camera lock was used.
        time_s: wall time of the run.
        warnings: each warning of the run, on one line.
        error: the error, on one line, when the run failed (then nothing was written).
        error_kind: ``"input"`` (bad options, input or output path) or ``"internal"``.
        skipped: the output existed already and was kept (``skip_existing``).
        skipped_packets: damaged video packets the motion pass skipped (their frames are missing).
        missing_frames: frames the input says it holds that did not decode (an early end; 0 where unknown).
        expected_frames: frames the input says it holds (``None`` where it says nothing usable).
        frames_realigned: frames the render pass repeated or dropped to give exactly the motion pass's frames
            (a damaged file can decode differently in the two passes).
        pix_fmt: the output's pixel format.
        kept_streams: the input's audio and subtitle streams the output kept.
        dropped_streams: why each stream the output container cannot hold was dropped.
    """

    input: str
    output: str
    frames: int = 0
    size_in: Tuple[int, int] = (0, 0)
    size_out: Tuple[int, int] = (0, 0)
    crop: float = 0.0
    system: str = ""
    filter: Optional[str] = None
    audio: bool = False
    replaced: int = 0
    frames_reused: int = 0
    locked_view: bool = False
    time_s: float = 0.0
    warnings: List[str] = field(default_factory=list)
    error: Optional[str] = None
    error_kind: Optional[str] = None
    skipped: bool = False
    skipped_packets: int = 0
    missing_frames: int = 0
    expected_frames: Optional[int] = None
    frames_realigned: int = 0
    pix_fmt: str = ""
    kept_streams: List[str] = field(default_factory=list)
    dropped_streams: List[str] = field(default_factory=list)

    @property
    def damaged(self) -> bool:
        """Whether the input had damage: packets skipped or frames missing."""
        return self.skipped_packets > 0 or self.missing_frames > 0

    @property
    def ok(self) -> bool:
        """The output was written (or, skipped, was there already)."""
        return self.error is None


class _Prepared(NamedTuple):
    info: VideoInfo
    fps: float
    device: torch.device
    estimator: MotionEstimator
    module: StabilizerModule
    out_size: Tuple[int, int]  # (height, width)


class _Plan(NamedTuple):
    module: StabilizerModule
    corrections: Tensor
    chosen_filter: Optional[str]
    locked_view: bool


def exists_error(path: str) -> StabilizeError:
    """The one-line refusal of an existing output, naming the flag that allows replacing it."""
    return StabilizeError(f"{path}: exists already; use -y/--overwrite to replace it")


def _check_side_output(flag: str, path: Optional[str], input: str, output: str, overwrite: bool) -> None:
    """A ``--transforms`` / ``--plot`` file must be writable and must not be the input or the output."""
    if path is None:
        return
    for other, name in ((input, "the input"), (output, "the output video")):
        if same_file(path, other):
            raise StabilizeError(f"{flag} {path}: is {name}; choose another name")
    try:
        check_writable_file(path, overwrite)
    except OutputExistsError:
        raise StabilizeError(f"{flag} {exists_error(path)}") from None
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


def _load_estimator(options: StabilizeOptions, cache: Optional[EstimatorCache] = None) -> MotionEstimator:
    """The motion estimator of ``options`` (BatchNorms folded: inference only), from ``cache`` when it has it."""
    full_frame = options.resolved_full_frame()
    key = (options.weights, options.refine, full_frame, options.keyframe_interval)
    if cache is not None and key in cache:
        return cache[key]
    where = options.weights if options.weights is not None else "the shipped weights"
    try:
        estimator = MotionEstimator.pretrained(refine_iterations=options.refine, weights=options.weights,
                                               full_frame=full_frame, keyframe_interval=options.keyframe_interval)
        fold_batch_norms(estimator.localization, inplace=True)  # inference only here
    except (FileNotFoundError, ValueError) as err:  # no file, or another format
        raise StabilizeError(f"--weights: {one_line(err)}") from None
    except Exception as err:  # torch.load's unpickling errors, a different architecture...
        raise StabilizeError(f"cannot load {where}: not a stn_stab localisation checkpoint "
                             f"({type(err).__name__})") from None
    if cache is not None:
        cache[key] = estimator
    return estimator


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


def _cores_after_decoding(batches: Iterable[FrameBatch], motion_input: AnyMotionInput,
                          device: torch.device) -> Iterator[FrameBatch]:
    # on the CPU, torch leaves the decoder a core while it decodes, and takes every core once it has finished
    # (a short clip is decoded while torch loads, and then the estimator gets every core)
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


def _prepare(input: str, output: str, options: StabilizeOptions, motion_input: Optional[AnyMotionInput],
             estimators: Optional[EstimatorCache]) -> _Prepared:
    """Every check that needs no decoding (options, input, output paths), then the estimator and the system."""
    options.validate()
    device = _device(options.device)
    if motion_input is not None and motion_input.decoder.config.path == os.fspath(input):
        info = require_frames(motion_input.decoder.info, 2)  # probed when its decoding started: not again
    else:
        info = probe_video(input, min_frames=2)
    if info.width < MIN_SIZE or info.height < MIN_SIZE:
        raise StabilizeError(f"{input}: frames too small ({info.width}x{info.height}); "
                             f"need at least {MIN_SIZE}x{MIN_SIZE}")
    try:
        check_output_path(input, output, overwrite=options.overwrite)
    except OutputExistsError:
        raise exists_error(output) from None
    _check_side_output("--transforms", options.transforms, input, output, options.overwrite)
    _check_side_output("--plot", options.plot, input, output, options.overwrite)
    if options.plot:
        pyplot()
    fps = _usable_fps(info.fps)
    estimator = _load_estimator(options, estimators)
    try:
        module = build_stabilizer(options.method, None if options.auto_filter else options.filter_name,
                                  options.level, fps=fps, estimator=estimator, crop_ratio=options.crop,
                                  lag_motion=options.lag_motion, still_camera=options.still_camera,
                                  cutoff_hz=options.cutoff_hz, window_s=options.window_s)
        out_size = module.output_size(info.height, info.width)
    except ValueError as err:
        raise StabilizeError(one_line(err)) from None
    return _Prepared(info, fps, device, estimator, module.to(device).eval(), out_size)


class _MotionResult(NamedTuple):
    motion: StreamedMotion
    raw_pts: List[int]  # as decoded: what the render pass's frames are aligned to
    pts: List[int]  # made strictly increasing: what the encoder gets
    decoded: Any  # the frames kept for the render pass, or None
    report: Optional[DecodeReport]


def _motion_pass(input: str, options: StabilizeOptions, job: _Prepared,
                 motion_input: Optional[AnyMotionInput]) -> _MotionResult:
    """Pass 1: the lagged motion of every frame, the timestamps, the frames kept for the render pass, and what
    the decoding found (damaged packets skipped, frames missing).

    The motion pass needs only luma: the stored plane as it is (the network standardises each image, so the
    range does not matter), shrunk by an integer factor in C (the estimator works at 120 px of height). One core
    decodes (FFmpeg single-threaded, in a thread of its own), the others estimate, so that FFmpeg's and torch's
    threads do not compete.
    """
    info, device = job.info, job.device
    pts: List[int] = []
    decoder = motion_decoder(input, info, strict=options.strict)
    if motion_input is None or motion_input.decoder.config != decoder.config:
        if motion_input is not None:
            motion_input.close()
        motion_input = MotionInput(decoder, cache_bytes=frame_cache_bytes(options))
    with motion_input, _progress(info.num_frames, "1/2 motion", options.progress) as bar:
        shrink = decoder.config.shrink
        reader = VideoReader(input, device=device, batch_size=max(options.batch_size, MOTION_BATCH_FRAMES),
                             pixel_format="luma", shrink=shrink, decode_threads=decoder.config.decode_threads,
                             info=info)
        batches = _cores_after_decoding(reader.batches_from(motion_input.frames), motion_input, device)
        motion = estimate_stream(_frames_of(batches, pts), job.estimator, job.module.lags(), on_batch=bar.update,
                                 shrink=shrink)
    # the last frames the motion pass decoded, as many as fitted the cache: the render pass converts them
    decoded = motion_input.decoded_frames()
    report = motion_input.decoder.last_report
    num_frames = motion.past_homo_cur.shape[0]
    if num_frames < 2:
        raise StabilizeError(f"{input}: only {num_frames} decodable frame(s); need at least 2")
    raw_pts = list(pts)
    pts, num_retimed = strictly_increasing(pts)
    if num_retimed:
        warnings.warn(f"{num_retimed} repeated or decreasing timestamp(s) moved forward by one tick",
                      RuntimeWarning, stacklevel=1)
    if motion.num_replaced:
        num_pairs = int(motion.valid.sum())
        warnings.warn(f"{motion.num_replaced} of {num_pairs} motion estimate(s) were non-finite or degenerate; "
                      "used no motion (identity) for those frame pairs", RuntimeWarning, stacklevel=1)
    return _MotionResult(motion, raw_pts, pts, decoded, report)


def _plan(options: StabilizeOptions, job: _Prepared, motion: StreamedMotion) -> _Plan:
    """The filter ``"auto"`` chooses (if asked), then the corrections of every frame (the path is small:
    ``T x L x 3 x 3``)."""
    info, module, chosen_filter = job.info, job.module, None
    if options.auto_filter:  # the filter systems all use lag 1 only, so the motion pass did not depend on the choice
        from stn_stab.selection.auto_select import choose_filter  # not needed (nor imported) otherwise

        choice = choose_filter(motion.past_homo_cur[1:, 0].double().cpu(), options.method, info.height, info.width,
                               job.fps, options.crop)
        module = build_stabilizer(options.method, choice.filter_name, choice.level, fps=job.fps,
                                  estimator=job.estimator, crop_ratio=options.crop,
                                  still_camera=options.still_camera).to(job.device).eval()
        chosen_filter = f"{choice.filter_name} {choice.level:g}"
    with torch.no_grad():
        corrections = module.plan(motion.past_homo_cur, motion.valid, info.height, info.width)
        locked_view = isinstance(module.planner, PathSmoothingPlanner) and module.planner.locks_view(
            motion.past_homo_cur, info.height, info.width)
    corrections, num_bad = _identity_where_non_finite(corrections)
    if num_bad:
        warnings.warn(f"{num_bad} planned correction(s) were non-finite; those frames are left uncorrected",
                      RuntimeWarning, stacklevel=1)
    return _Plan(module, corrections, chosen_filter, bool(locked_view))


def _write_side_outputs(options: StabilizeOptions, info: VideoInfo, motion: StreamedMotion, corrections: Tensor,
                        pts: List[int]) -> List[AtomicOutputFile]:
    """The transforms and the plot, to temporary files that are renamed together with the video at the end.
    The caller discards them if anything fails later."""
    side_files: List[AtomicOutputFile] = []
    if not (options.transforms or options.plot):
        return side_files
    raw, smooth = camera_paths(motion.past_homo_cur, corrections, info.height, info.width)
    try:
        if options.transforms:
            side_files.append(AtomicOutputFile(options.transforms, options.overwrite))
            write_transforms(side_files[-1].temp_path, corrections.cpu(), raw, smooth, pts, info.time_base)
        if options.plot:
            side_files.append(AtomicOutputFile(options.plot, options.overwrite))
            write_plot(side_files[-1].temp_path, raw, smooth, [float(p * info.time_base) for p in pts])
    except BaseException:
        for side in side_files:
            side.discard()
        raise
    return side_files


def _render_reader(input: str, options: StabilizeOptions, job: _Prepared, module: StabilizerModule,
                   planar: bool) -> VideoReader:
    device = job.device
    if planar:
        # the decoded YUV planes are moved as they are and encoded as they are: no colour conversions
        return VideoReader(input, batch_size=options.batch_size, dtype=torch.uint8, pixel_format="yuv420p",
                           info=job.info, strict=options.strict)
    # whole-pixel shifts (and, on the CPU, OpenCV's warp) work on uint8: no float copies of the frames
    dtype = torch.uint8 if module.synthesis == "translate" or device.type == "cpu" else torch.float32
    # a float warp batch holds frames, sampling grid and output at once: half the batch bounds memory
    render_batch = options.batch_size if dtype == torch.uint8 else max(1, options.batch_size // 2)
    return VideoReader(input, device=device, batch_size=render_batch, dtype=dtype, info=job.info,
                       strict=options.strict)


class _Rendered(NamedTuple):
    frames_reused: int
    audio: bool
    realigned: int
    pix_fmt: str
    kept_streams: List[str]
    dropped_streams: List[str]


def _render_pass(input: str, output: str, options: StabilizeOptions, job: _Prepared, plan: _Plan,
                 passed: _MotionResult) -> _Rendered:
    """Pass 2: render and encode every frame, exactly the motion pass's frames (aligned to its timestamps)."""
    info, fps = job.info, job.fps
    pts, decoded = passed.pts, passed.decoded
    out_h, out_w = job.out_size
    out_format = output_pixel_format(info, "libx264")
    if out_format.loss:
        warnings.warn(f"{input}: {out_format.loss}", FormatLossWarning, stacklevel=1)
    with _progress(len(pts), "2/2 render", options.progress) as bar:
        # renders_packed_i420 also requires a yuv420p output: another format is rendered from RGB
        planar = job.device.type == "cpu" and renders_packed_i420(info)
        reader = _render_reader(input, options, job, plan.module, planar)
        if decoded is not None and not decoded.can_replay(reader.decoder):
            decoded = None  # kept as packed I420 (a process's), and this pass reads RGB
        frames_reused = len(decoded) if decoded is not None else 0
        color = planar_color(info) if planar else None
        alignment = Alignment()
        # audio_from always: a file with subtitles and no audio keeps its subtitles
        with VideoWriter(output, fps=info.fps_fraction if fps == info.fps else fps, width=out_w,
                         height=out_h, crf=options.crf, pix_fmt=out_format.pix_fmt, time_base=info.time_base,
                         rotation=info.rotation or None, audio_from=input, color=color,
                         sample_aspect_ratio=info.sample_aspect_ratio, overwrite=options.overwrite,
                         strict=options.strict) as writer:
            write = writer.write_yuv420 if planar else writer.write
            black = 0 if color is not None and color.full_range else 16
            start = 0
            # the frames the motion pass kept are converted, only those before them decoded again
            # and aligned to the motion pass's timestamps: frame-threaded decoding can conceal damage differently
            # from the motion pass's, and frames paired by position would get the wrong corrections and stamps
            images = iter(reader.decoder) if decoded is None else decoded.replay(reader.decoder)
            source = reader.batches_from(align_to_pts(images, passed.raw_pts, alignment, path=input))
            # the next batches are decoded (or converted) in a thread while this one is rendered and encoded
            frames = _frames_of(prefetch(source, depth=2))
            for rendered in render_stream(frames, plan.module, plan.corrections, black_level=black):
                write(rendered.cpu(), pts=pts[start:start + rendered.shape[0]])
                start += rendered.shape[0]
                bar.update(rendered.shape[0])
    return _Rendered(frames_reused, writer.has_audio, alignment.repeated + alignment.dropped, out_format.pix_fmt,
                     list(getattr(writer, "kept_streams", [])), list(getattr(writer, "dropped_streams", [])))


def run_stabilize(input: str, output: str, options: StabilizeOptions,
                  motion_input: Optional[AnyMotionInput] = None,
                  estimators: Optional[EstimatorCache] = None) -> StabilizeReport:
    """Stabilise ``input`` into ``output``; warnings are issued (``RuntimeWarning``), not collected.

    Args:
        input: the input video (never modified).
        output: the output video; an existing file is refused unless ``options.overwrite``, and then replaced
            only on success.
        options: how (validated here).
        motion_input: the motion pass's frames, when their decoding was started already
            (:meth:`MotionInput.start`); used if it reads ``input`` as the motion pass does, and closed. Its
            frame cache is used as it is.
        estimators: loaded estimators to reuse (and to add this run's to), for runs over many files.

    Raises:
        StabilizeError, VideoError, OSError: bad options or input, an unusable output path; nothing has been
            written then. Non-finite motion is not an error: it becomes no motion, with a warning.
    """
    start = time.perf_counter()
    input, output = os.fspath(input), os.fspath(output)
    job = _prepare(input, output, options, motion_input, estimators)
    passed = _motion_pass(input, options, job, motion_input)
    motion, pts = passed.motion, passed.pts
    plan = _plan(options, job, motion)
    side_files = _write_side_outputs(options, job.info, motion, plan.corrections, pts)
    try:
        try:
            rendered = _render_pass(input, output, options, job, plan, passed)
        except OutputExistsError:  # it appeared while this run worked
            raise exists_error(output) from None
        for side in side_files:
            side.commit()
    finally:
        for side in side_files:
            side.discard()  # a no-op once committed
    report = passed.report
    out_h, out_w = job.out_size
    system = describe(plan.module) + (f", filter {plan.chosen_filter} (auto)" if plan.chosen_filter else "")
    return StabilizeReport(input=input, output=output, frames=len(pts), size_in=(job.info.width, job.info.height),
                           size_out=(out_w, out_h), crop=options.crop, system=system, filter=plan.chosen_filter,
                           audio=rendered.audio, replaced=motion.num_replaced, frames_reused=rendered.frames_reused,
                           locked_view=plan.locked_view, time_s=time.perf_counter() - start,
                           skipped_packets=report.skipped_packets if report else 0,
                           missing_frames=report.missing_frames if report else 0,
                           expected_frames=report.expected_frames if report else None,
                           frames_realigned=rendered.realigned, pix_fmt=rendered.pix_fmt,
                           kept_streams=rendered.kept_streams, dropped_streams=rendered.dropped_streams)


def stabilize_file(input: Union[str, os.PathLike], output: Union[str, os.PathLike],
                   options: Optional[StabilizeOptions] = None, **overrides: Any) -> StabilizeReport:
    """Stabilise one video file.

    Example:
        >>> report = stabilize_file("shaky.mp4", "stable.mp4", method="translation-filter")  # doctest: +SKIP
        >>> report.frames, report.size_out, report.warnings  # doctest: +SKIP

    Args:
        input: the input video (never modified).
        output: the output video (``.mp4``, ``.mov``, ``.mkv``, ``.m4v``); an existing file is refused
            (:class:`StabilizeError`) unless ``overwrite=True``, and then replaced only on success.
        options: the options (default: :class:`StabilizeOptions`'s, those of ``stn-stab stabilize``).
        **overrides: options to change, by name (``method="translation-filter"``, ``crop=0.15``...).

    Returns:
        The report; its :attr:`~StabilizeReport.warnings` are also issued as ``RuntimeWarning``.

    Raises:
        TypeError: an override that is not an option.
        StabilizeError, VideoError, OSError: bad options or input, an unusable output path; nothing has been
            written then.
    """
    options = StabilizeOptions.make(options, **overrides)
    report, caught = collect_warnings(lambda: run_stabilize(input, output, options))
    for text in caught:
        warnings.warn(text, RuntimeWarning, stacklevel=2)
    return report


def collect_warnings(action) -> Tuple[Any, List[str]]:
    """Run ``action()``; its result and the distinct ``RuntimeWarning`` messages it issued, each on one line.
    The warnings are not shown (other categories pass through)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        result = action()
    texts: List[str] = []
    for item in caught:
        if issubclass(item.category, RuntimeWarning):
            texts.append(one_line(item.message))
        else:
            warnings.warn_explicit(item.message, item.category, item.filename, item.lineno)
    report_texts = list(dict.fromkeys(texts))
    if isinstance(result, StabilizeReport):
        result.warnings = report_texts
    return result, report_texts
