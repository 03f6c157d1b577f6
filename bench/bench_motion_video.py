"""Motion estimation on video: inter-frame corner error against the true camera motion, beside OpenCV peers.

Clips (all with a known ``prev_homo_cur``; every frame gets fresh sensor noise, 8-bit rounding and JPEG
compression, so consecutive frames differ as in a real video):

* procedural scenes (:func:`stn_stab.data.moving_objects.render_moving_objects_video`): a nearly still,
  shaken camera (a slow eased tilt of at most 0.5 px a frame plus jitter, both part of the true motion) over a
  dead-leaves background, with textured objects covering 5, 20 or 40 % of the frame that move on their own in
  stretches; the 20 % scene also dark, blurred and low-texture, and one clip at ``--large-size`` (720p);
* the shared real clips (``/work/shared/data/clips``, skipped when absent) shaken by the same kind of shake
  (:func:`stn_stab.data.moving_objects.shake_clip`). Their reference is the shake alone: the clips' own camera
  motion adds to every method's error alike (the "own motion" column gives its size, measured by the OpenCV
  recipe on the unshaken clip).

Methods: ours (:class:`stn_stab.motion.MotionEstimator` variants, and the feature-track estimator
:class:`stn_stab.motion.classical.FeatureTrackMotionEstimator`) and three OpenCV peers: the recipe GFTT +
``calcOpticalFlowPyrLK`` + ``estimateAffinePartial2D`` (RANSAC), ORB + RANSAC homography, and ECC
(``findTransformECC``, homography). Per clip and method: mean / median / p95 / p99 / max corner error (px of
the clip), the share of frames over 1 and 2 px, and the motion pass's time per frame (estimation only).

Run (a few minutes on 2 cores)::

    PYTHONPATH=. python bench/bench_motion_video.py [--frames 90] [--size 576x324] [--large-size 1280x720]
        [--large-frames 60] [--methods ...] [--clips ...] [--out bench/results/motion_video.md]
"""

from __future__ import annotations

import argparse
import os
import time
import warnings
from typing import Callable, Dict, List, NamedTuple, Optional, Tuple

import cv2
import numpy as np
import torch
from _common import RESULTS_DIR, SHARED_CLIPS, grey_uint8, machine_info, markdown_table, write_report
from kornia.filters import gaussian_blur2d
from torch import Tensor

from stn_stab.data.dataset import border_free_crop_ratio
from stn_stab.data.moving_objects import near_still_shake, render_moving_objects_video, shake_clip
from stn_stab.metrics.functional.motion_error import _motion_parameter_error_update
from stn_stab.motion.classical import FeatureTrackMotionEstimator
from stn_stab.motion.estimator import MotionEstimator, sanitize_homographies


class Clip(NamedTuple):
    name: str
    frames: Tensor          # (T, 3, H, W) float in [0, 1], on the 8-bit grid
    prev_homo_cur: Tensor   # (T - 1, 3, 3) float64
    note: str


#: ``estimate(frames (T, 3, H, W)) -> prev_homo_cur (T - 1, 3, 3)``
Method = Callable[[Tensor], Tensor]


# ------------------------------------------------------------------------------------------------ clips

def _degrade(frames: Tensor, condition: str, generator: torch.Generator, jpeg: int) -> Tensor:
    """A photometric condition, fresh noise per frame, 8-bit rounding and JPEG at quality ``jpeg``."""
    x = frames
    sigma = 1.0 / 255.0
    if condition == "dark":
        x = 0.25 * x.clamp_min(0.0) ** 2.5
        sigma = 0.01
    elif condition == "blurred":
        x = gaussian_blur2d(x, (11, 11), (1.5, 1.5), border_type="reflect")
    elif condition != "clean":
        raise ValueError(condition)
    x = x + sigma * torch.randn(x.shape, generator=generator, dtype=x.dtype)
    x = ((x.clamp(0.0, 1.0) * 255.0).round()).to(torch.uint8)
    if jpeg > 0:
        out = []
        for frame in x.permute(0, 2, 3, 1).numpy():
            ok, data = cv2.imencode(".jpg", np.ascontiguousarray(frame[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, jpeg])
            out.append(cv2.imdecode(data, cv2.IMREAD_COLOR)[..., ::-1].copy())
        x = torch.from_numpy(np.stack(out)).permute(0, 3, 1, 2)
    return x.float() / 255.0


def _read_clip(path: str, max_frames: int) -> Tensor:
    import av

    frames = []
    with av.open(path) as container:
        for frame in container.decode(video=0):
            frames.append(torch.from_numpy(frame.to_ndarray(format="rgb24")).permute(2, 0, 1))
            if len(frames) >= max_frames:
                break
    return torch.stack(frames).float() / 255.0


class ClipSpec(NamedTuple):
    """What to build: a procedural scene (``kind`` "procedural") or a shared clip (``kind`` "shared")."""

    name: str
    kind: str
    seed: int
    size: Tuple[int, int]
    frames: int
    coverage: float = 0.0
    condition: str = "clean"
    low_texture: bool = False
    path: str = ""


def clip_specs(args: argparse.Namespace) -> List[ClipSpec]:
    """The clips selected by ``--clips`` (by name, by the part before the first '-', or 'all')."""
    size, frames, seed = args.size, args.frames, args.seed
    specs = [
        ClipSpec("objects05", "procedural", seed + 10, size, frames, 0.05),
        ClipSpec("objects20", "procedural", seed + 20, size, frames, 0.20),
        ClipSpec("objects40", "procedural", seed + 30, size, frames, 0.40),
        ClipSpec("objects20-dark", "procedural", seed + 20, size, frames, 0.20, "dark"),
        ClipSpec("objects20-blurred", "procedural", seed + 20, size, frames, 0.20, "blurred"),
        ClipSpec("objects20-lowtexture", "procedural", seed + 40, size, frames, 0.20, low_texture=True),
    ]
    if args.large_frames > 0:
        specs.append(ClipSpec("objects20-large", "procedural", seed + 50, args.large_size, args.large_frames, 0.20))
    for k, name in enumerate(("bikes", "carphone_pristine")):
        path = os.path.join(SHARED_CLIPS, name + ".mp4")
        if os.path.exists(path):
            specs.append(ClipSpec(name, "shared", seed + 60 + k, (0, 0), frames, path=path))
    selected = set(args.clips)
    return [c for c in specs if "all" in selected or c.name in selected or c.name.split("-")[0] in selected]


def build_clip(spec: ClipSpec, jpeg: int) -> Tuple[Clip, Tensor]:
    """The clip and a mask ``(T - 1,)`` of the pairs that are scored (all, or for a shared clip the pairs whose
    own camera motion is below :data:`STILL_PX`)."""
    if spec.kind == "procedural":
        g = torch.Generator().manual_seed(spec.seed)
        clip = render_moving_objects_video(spec.frames, spec.size[1], spec.size[0], g, coverage=spec.coverage,
                                           low_texture=spec.low_texture)
        shown = float(clip.object_mask.flatten(1).mean(1).mean())
        video = _degrade(clip.frames, spec.condition, torch.Generator().manual_seed(spec.seed + 1), jpeg)
        note = (f"{spec.size[0]}x{spec.size[1]}, {spec.frames} frames, objects {100 * shown:.0f} % of the frame, "
                f"moving in {100 * float(clip.moving.float().mean()):.0f} % of the pairs, {spec.condition}"
                + (", low-texture background" if spec.low_texture else ""))
        return Clip(spec.name, video, clip.prev_homo_cur, note), torch.ones(spec.frames - 1, dtype=torch.bool)
    stable = _read_clip(spec.path, spec.frames)
    h, w = stable.shape[-2:]
    shake = near_still_shake(stable.shape[0], h, w, torch.Generator().manual_seed(spec.seed))
    crop = border_free_crop_ratio(shake, h, w)
    shaken = shake_clip(stable, shake, crop)
    video = _degrade(shaken.frames, "clean", torch.Generator().manual_seed(spec.seed + 10), jpeg)
    own, tracked = _own_motion_px(stable)
    scored = (own < STILL_PX) & tracked
    note = (f"{video.shape[-1]}x{video.shape[-2]}, {video.shape[0]} frames, shaken; scored: the "
            f"{int(scored.sum())} pairs where the source camera is still (its own motion, measured by the "
            f"feature-track estimator on the unshaken clip, < {STILL_PX} px; its mean there "
            f"{float(own[scored].mean()) if bool(scored.any()) else float('nan'):.2f} px, part of every "
            f"method's error)")
    return Clip(spec.name, video, shaken.prev_homo_cur, note), scored


#: a shared clip's pairs are scored where its own camera moves less than this (px): the reference is the shake
STILL_PX = 0.5


def _own_motion_px(frames: Tensor) -> Tuple[Tensor, Tensor]:
    """Per-pair corner displacement (px) of a clip's own camera motion, by the feature-track estimator, and
    whether the tracks held (a cut or a failure leaves under a tenth of the corners as inliers)."""
    homo, confidence = FeatureTrackMotionEstimator(max_side=0).forward_with_confidence(frames)
    eye = torch.eye(3, dtype=torch.float64).expand_as(homo)
    return corner_errors(homo.double(), eye, frames.shape[-2], frames.shape[-1]), confidence >= 0.1


# ---------------------------------------------------------------------------------------------- methods

def opencv_recipe(frames: Tensor) -> Tensor:
    """The common OpenCV recipe: GFTT (200 corners) + pyramidal LK + ``estimateAffinePartial2D`` RANSAC."""
    grey = grey_uint8(frames)
    out = []
    for prev, cur in zip(grey[:-1], grey[1:], strict=True):
        homo = np.eye(3)
        p0 = cv2.goodFeaturesToTrack(prev, maxCorners=200, qualityLevel=0.01, minDistance=30, blockSize=3)
        if p0 is not None and len(p0) >= 3:
            p1, status, _ = cv2.calcOpticalFlowPyrLK(prev, cur, p0, None)
            good = status[:, 0] == 1
            if good.sum() >= 3:
                affine, _ = cv2.estimateAffinePartial2D(p1[good], p0[good], method=cv2.RANSAC)
                if affine is not None:
                    homo = np.vstack([affine, [0.0, 0.0, 1.0]])
        out.append(homo)
    return torch.from_numpy(np.stack(out))


def orb_ransac(frames: Tensor) -> Tensor:
    """ORB (1000 features) + Hamming cross-check matching + RANSAC homography (3 px), cur -> prev."""
    grey = grey_uint8(frames)
    orb = cv2.ORB_create(1000)
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
    features = [orb.detectAndCompute(g, None) for g in grey]
    out = []
    for (kp0, d0), (kp1, d1) in zip(features[:-1], features[1:], strict=True):
        homo = None
        if d0 is not None and d1 is not None:
            matches = matcher.match(d1, d0)
            if len(matches) >= 4:
                src = np.float32([kp1[m.queryIdx].pt for m in matches]).reshape(-1, 1, 2)
                dst = np.float32([kp0[m.trainIdx].pt for m in matches]).reshape(-1, 1, 2)
                homo, _ = cv2.findHomography(src, dst, cv2.RANSAC, 3.0)
        out.append(np.eye(3) if homo is None or not np.isfinite(homo).all() else homo)
    return torch.from_numpy(np.stack(out))


def ecc(frames: Tensor) -> Tensor:
    """ECC (``findTransformECC``, homography, 50 iterations, eps 1e-5, Gaussian 5) from the identity.

    With ``prev`` as the template the warp maps its pixels into ``cur``: ``cur_homo_prev``; inverted.
    """
    grey = [g.astype(np.float32) for g in grey_uint8(frames)]
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-5)
    out = []
    for prev, cur in zip(grey[:-1], grey[1:], strict=True):
        warp = np.eye(3, dtype=np.float32)
        try:
            _, warp = cv2.findTransformECC(prev, cur, warp, cv2.MOTION_HOMOGRAPHY, criteria, None, 5)
            homo = np.linalg.inv(warp.astype(np.float64))
        except (cv2.error, np.linalg.LinAlgError):
            homo = np.eye(3)
        out.append(homo if np.isfinite(homo).all() else np.eye(3))
    return torch.from_numpy(np.stack(out))


def ours(**kwargs) -> Method:
    estimator = MotionEstimator.pretrained(**kwargs).eval()

    def estimate(frames: Tensor) -> Tensor:
        with torch.inference_mode():
            return estimator(frames)

    return estimate


def feature_tracks(**kwargs) -> Method:
    estimator = FeatureTrackMotionEstimator(**kwargs)
    return lambda frames: estimator(frames)


METHODS: Dict[str, Callable[[], Method]] = {
    "ours: STN crop (translation systems)": lambda: ours(full_frame=False),
    "ours: STN full frame (warp systems)": lambda: ours(full_frame=True),
    "ours: lk (GFTT + LK + RANSAC similarity)": lambda: feature_tracks(),
    "ours: lk homography": lambda: feature_tracks(model="homography"),
    "OpenCV GFTT + LK + estimateAffinePartial2D": lambda: opencv_recipe,
    "OpenCV ORB + RANSAC homography": lambda: orb_ransac,
    "OpenCV ECC (homography)": lambda: ecc,
}
#: short names for ``--methods``
SHORT = {"stn-crop": "ours: STN crop (translation systems)", "stn-full": "ours: STN full frame (warp systems)",
         "lk": "ours: lk (GFTT + LK + RANSAC similarity)", "lk-homography": "ours: lk homography",
         "opencv": "OpenCV GFTT + LK + estimateAffinePartial2D", "orb": "OpenCV ORB + RANSAC homography",
         "ecc": "OpenCV ECC (homography)"}


def register_variant(short: str, name: str, factory: Callable[[], Method]) -> None:
    METHODS[name] = factory
    SHORT[short] = name


# the robust refinement's candidates (MotionEstimator(loss=...)), and more Gauss-Newton steps for them
for _loss in ("tukey", "geman_mcclure"):
    register_variant(f"stn-crop-{_loss}", f"ours: STN crop, {_loss} IRLS",
                     lambda loss=_loss: ours(full_frame=False, loss=loss))
    register_variant(f"stn-full-{_loss}", f"ours: STN full frame, {_loss} IRLS",
                     lambda loss=_loss: ours(full_frame=True, loss=loss))
    register_variant(f"stn-full-{_loss}-more", f"ours: STN full frame, {_loss} IRLS, 2 + 5 steps",
                     lambda loss=_loss: ours(full_frame=True, loss=loss, lk_iterations=2, lk_coarse_iterations=5))


# ---------------------------------------------------------------------------------------------- metrics

def corner_errors(estimated: Tensor, true: Tensor, height: int, width: int) -> Tensor:
    """Per-pair mean corner error (px); unusable estimates are replaced by the identity first."""
    cleaned, _ = sanitize_homographies(estimated.double())
    corner_px, _, num_valid, _ = _motion_parameter_error_update(cleaned, true.double(), height, width)
    if int(num_valid) != true.shape[0]:
        raise RuntimeError("a true homography is unusable")
    return corner_px


def summarise(error: Tensor) -> Dict[str, float]:
    e = error.double()
    return {"mean": float(e.mean()), "median": float(e.median()), "p95": float(torch.quantile(e, 0.95)),
            "p99": float(torch.quantile(e, 0.99)), "max": float(e.max()),
            "over1": 100.0 * float((e > 1.0).double().mean()), "over2": 100.0 * float((e > 2.0).double().mean())}


def _clip_results(job: Tuple[ClipSpec, argparse.Namespace, List[str]]) -> Tuple[str, str, Dict[str, Dict]]:
    """Build one clip and run every method on it (one worker of ``--jobs``)."""
    spec, args, names = job
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    tic = time.perf_counter()
    clip, scored = build_clip(spec, args.jpeg)
    print(f"clip {clip.name}: {clip.note} ({time.perf_counter() - tic:.0f} s)", flush=True)
    results: Dict[str, Dict] = {}
    height, width = clip.frames.shape[-2:]
    for name in names:
        estimate = METHODS[name]()
        estimate(clip.frames[:3])  # warm-up (weights, kernels for this size)
        tic = time.perf_counter()
        homo = estimate(clip.frames)
        seconds = time.perf_counter() - tic
        error = corner_errors(homo, clip.prev_homo_cur, height, width)
        stats = summarise(error[scored])
        stats["ms_per_frame"] = 1000.0 * seconds / clip.frames.shape[0]
        order = torch.argsort(torch.where(scored, error, torch.zeros_like(error)), descending=True)
        stats["worst_pairs"] = [int(i) for i in order[:5]]
        results[name] = stats
        print(f"{clip.name:>22s} | {name}: mean {stats['mean']:.3f} median {stats['median']:.3f} "
              f"p99 {stats['p99']:.3f} max {stats['max']:.3f} >1px {stats['over1']:.1f} % "
              f"{stats['ms_per_frame']:.1f} ms/frame", flush=True)
    return clip.name, clip.note, results


def run(args: argparse.Namespace) -> Tuple[str, Dict]:
    names = [SHORT.get(m, m) for m in args.methods]
    for name in names:
        if name not in METHODS:
            raise SystemExit(f"unknown method {name!r}; choose from {', '.join(SHORT)}")
    specs = clip_specs(args)
    info = machine_info(args.threads)
    jobs = [(spec, args, names) for spec in specs]
    if args.jobs > 1:
        import multiprocessing

        with multiprocessing.get_context("fork").Pool(args.jobs) as pool:
            done = pool.map(_clip_results, jobs, chunksize=1)
    else:
        done = [_clip_results(job) for job in jobs]
    notes = {clip: note for clip, note, _ in done}
    results: Dict[str, Dict[str, Dict]] = {name: {clip: r[name] for clip, _, r in done} for name in names}
    clips = [clip for clip, _, _ in done]

    md = ["# Motion on video: inter-frame corner error against the true camera motion", "",
          f"Machine: {info['cpu']}, {info['cores']} cores; {args.jobs} clip(s) at a time, {args.threads} "
          f"thread(s) each; torch {info['torch']}, OpenCV {info['opencv']}; {info['utc']}. Seed {args.seed}, "
          f"JPEG quality {args.jpeg}.", ""]
    md += ["Clips:", ""] + [f"- `{c}`: {notes[c]}" for c in clips] + [""]
    headers = ["method", "mean", "median", "p95", "p99", "max", "% > 1 px", "% > 2 px", "ms/frame"]
    for clip in clips:
        rows = [[name, *(results[name][clip][k] for k in ("mean", "median", "p95", "p99", "max", "over1",
                                                          "over2", "ms_per_frame"))] for name in names]
        md += [f"## {clip}", "", markdown_table(headers, rows, digits=2), ""]
    # all clips together: the mean of the per-clip means, and the worst clip's p99 / max / shares
    rows = []
    for name in names:
        r = results[name]
        rows.append([name, float(np.mean([r[c]["mean"] for c in clips])), max(r[c]["p99"] for c in clips),
                     max(r[c]["max"] for c in clips), max(r[c]["over1"] for c in clips),
                     max(r[c]["over2"] for c in clips)])
    md += ["## All clips", "", "Mean of the per-clip means; the worst clip's p99, max and shares.", "",
           markdown_table(["method", "mean of means", "worst p99", "worst max", "worst % > 1 px",
                           "worst % > 2 px"], rows, digits=2), ""]
    data = {"settings": {k: v for k, v in vars(args).items()}, "machine": info, "clips": notes,
            "results": results}
    return "\n".join(md), data


def _size(text: str) -> Tuple[int, int]:
    w, h = text.lower().split("x")
    return int(w), int(h)


def main(argv: Optional[List[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=90, help="frames of each clip (90)")
    parser.add_argument("--size", type=_size, default=(576, 324), help="procedural clips' size WxH (576x324)")
    parser.add_argument("--large-size", type=_size, default=(1280, 720), help="the large clip's size (1280x720)")
    parser.add_argument("--large-frames", type=int, default=60, help="the large clip's frames; 0: none (60)")
    parser.add_argument("--jpeg", type=int, default=90, help="JPEG quality of every frame; 0: none (90)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2, help="torch and OpenCV threads per clip (2)")
    parser.add_argument("--jobs", type=int, default=1, help="clips processed at a time, in processes (1)")
    parser.add_argument("--methods", nargs="+", default=["all"],
                        help=f"methods (short names: {', '.join(SHORT)}; 'all')")
    parser.add_argument("--clips", nargs="+", default=["all"],
                        help="clips: objects05 objects20 objects40 objects20-dark objects20-blurred "
                             "objects20-lowtexture objects20-large bikes carphone_pristine, a prefix, or 'all'")
    parser.add_argument("--out", default=os.path.join(RESULTS_DIR, "motion_video.md"))
    args = parser.parse_args(argv)
    if args.methods == ["all"]:
        args.methods = list(SHORT)
    if args.frames < 3:
        parser.error("--frames must be >= 3")
    warnings.filterwarnings("ignore", category=UserWarning)
    markdown, data = run(args)
    json_path = write_report(markdown, data, args.out)
    print("\n" + markdown)
    print(f"\nwrote {args.out} and {json_path}")


if __name__ == "__main__":
    main()
