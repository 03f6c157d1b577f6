"""Accuracy and speed of pairwise motion estimation: the shipped STN against OpenCV's ORB+RANSAC and ECC.

Pairs are rendered from real photographs never used in training (scikit-image's bundled photos) at the
network's 160x120 with the default jitter distribution (``JitterRange()``) and a fixed seed, under four
photometric conditions applied identically to both images of a pair (``_common.degrade_pairs``): clean,
dark (gamma + noise), blurred and low-contrast. For each method it reports the mean / median / 90th
percentile corner error (px at 160x120, ``corner_error_px``), MSE3 (thesis Ch. 4.3.2: MSE between the true
and estimated 8-parameter vectors in normalised coordinates), failures and throughput (pairs/s, estimation
only, median of ``--repeats`` runs).

Run (15-20 min for 1,000 pairs on 2 cores, mostly the Lucas-Kanade variants and ECC)::

    PYTHONPATH=. python bench/bench_alignment.py [--pairs 1000] [--seed 0] [--threads 2] [--weights W.pt]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
import warnings
from typing import Callable, Dict, List, NamedTuple, Optional, Tuple

import cv2
import numpy as np
import torch
from _common import (
    CONDITIONS,
    RESULTS_DIR,
    SKIMAGE_PHOTOS,
    degrade_pairs,
    grey_uint8,
    load_photos,
    machine_info,
    markdown_table,
    quantize,
    write_report,
)
from torch import Tensor

from lightning_modules.alignment import corner_error_px
from stn_stab.data.random_warp_pairs import JitterRange, RandomWarpPairs, render_pair
from stn_stab.geometry import homography_to_params, pixel_to_normalized
from stn_stab.motion.checkpoint import DEFAULT_WEIGHTS, checkpoint_metrics, load_localization
from stn_stab.motion.estimator import sanitize_homographies
from stn_stab.motion.localization import NET_HEIGHT, NET_WIDTH, LocalizationNet, prepare_frames
from stn_stab.motion.refine import lucas_kanade_refine
from stn_stab.motion.transformer import estimate_prepared

BATCH = 256
ORB_FEATURES = 1000
RANSAC_PX = 3.0
#: ORB settings for 160x120 images: OpenCV's defaults (31 px patch and border, FAST threshold 20) leave
#: keypoints only in the central ~100x60 px and none in dark or blurred images. A fairer peer, reported too.
ORB_SMALL_IMAGE = {"edgeThreshold": 10, "patchSize": 15, "fastThreshold": 5}
ORB_TUNED = "ORB+RANSAC (small-image settings)"
ECC_ITERATIONS = 50
ECC_EPS = 1e-5
ECC_GAUSS = 5


class PairSet(NamedTuple):
    """Pairs in every form the methods need (conversions are data preparation, not timed).

    Attributes:
        ref: ``(N, 3, 120, 160)`` RGB in ``[0, 1]``.
        cur: ``(N, 3, 120, 160)`` RGB in ``[0, 1]``; ``cur(x) = ref(ref_homo_cur(x))``.
        ref_grey: ``N`` ``(120, 160)`` uint8 grey arrays of ``ref``.
        cur_grey: ``N`` ``(120, 160)`` uint8 grey arrays of ``cur``.
        ref_homo_cur_norm: ``(N, 3, 3)`` float64 true motion, normalised coordinates.
    """

    ref: Tensor
    cur: Tensor
    ref_grey: List[np.ndarray]
    cur_grey: List[np.ndarray]
    ref_homo_cur_norm: Tensor


#: ``estimate(pairs) -> (ref_homo_cur_norm (N, 3, 3) float64, failures)``
Estimator = Callable[[PairSet], Tuple[Tensor, int]]


def make_pairset(ref: Tensor, cur: Tensor, true_norm: Tensor) -> PairSet:
    return PairSet(ref, cur, grey_uint8(ref), grey_uint8(cur), true_norm.double())


def _pixel_to_norm(ref_homo_cur_pix: np.ndarray) -> Tensor:
    """A 160x120 pixel homography (numpy) to normalised coordinates, float64 ``(3, 3)``."""
    homo = torch.from_numpy(np.asarray(ref_homo_cur_pix, dtype=np.float64))[None]
    return pixel_to_normalized(homo, NET_HEIGHT, NET_WIDTH)[0]


def identity(pairs: PairSet) -> Tuple[Tensor, int]:
    """No motion: the baseline (its MSE3 is the thesis's mean PR1^2)."""
    return torch.eye(3, dtype=torch.float64).expand(pairs.ref.shape[0], 3, 3).clone(), 0


def stn(net: LocalizationNet, refine_iterations: int, lucas_kanade: bool, batch: int = BATCH) -> Estimator:
    """The shipped STN, batched: network (+ ``refine_iterations`` network refinements) (+ Lucas-Kanade with
    :func:`lucas_kanade_refine`'s defaults). Grey conversion and standardisation are timed too."""

    def estimate(pairs: PairSet) -> Tuple[Tensor, int]:
        out: List[Tensor] = []
        with torch.inference_mode():
            for start in range(0, pairs.ref.shape[0], batch):
                ref = prepare_frames(pairs.ref[start:start + batch])
                cur = prepare_frames(pairs.cur[start:start + batch])
                homo = estimate_prepared(net, ref, cur, refine_iterations)
                if lucas_kanade:
                    homo = lucas_kanade_refine(ref, cur, homo)
                out.append(homo)
        homo, replaced = sanitize_homographies(torch.cat(out).double())
        return homo, replaced

    return estimate


def orb_ransac(**orb_options: int) -> Estimator:
    """ORB (1000 features) + brute-force Hamming matching with cross-check + RANSAC homography (3 px).

    ``findHomography(cur_points, ref_points)`` maps ``cur`` to ``ref``: it is ``ref_homo_cur`` in pixels.
    Fewer than 4 matches or no homography: identity, counted as a failure. ``orb_options`` go to
    ``cv2.ORB_create`` (none: OpenCV's defaults).
    """

    def estimate(pairs: PairSet) -> Tuple[Tensor, int]:
        orb = cv2.ORB_create(ORB_FEATURES, **orb_options)
        matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
        out = torch.empty(len(pairs.ref_grey), 3, 3, dtype=torch.float64)
        failures = 0
        for i, (ref, cur) in enumerate(zip(pairs.ref_grey, pairs.cur_grey, strict=True)):
            homo = None
            ref_kp, ref_desc = orb.detectAndCompute(ref, None)
            cur_kp, cur_desc = orb.detectAndCompute(cur, None)
            if ref_desc is not None and cur_desc is not None:
                matches = matcher.match(cur_desc, ref_desc)
                if len(matches) >= 4:
                    cur_pts = np.float32([cur_kp[m.queryIdx].pt for m in matches]).reshape(-1, 1, 2)
                    ref_pts = np.float32([ref_kp[m.trainIdx].pt for m in matches]).reshape(-1, 1, 2)
                    homo, _ = cv2.findHomography(cur_pts, ref_pts, cv2.RANSAC, RANSAC_PX)
            if homo is None or not np.isfinite(homo).all() or abs(np.linalg.det(homo)) < 1e-12:
                failures += 1
                out[i] = torch.eye(3, dtype=torch.float64)
            else:
                out[i] = _pixel_to_norm(homo)
        return out, failures

    return estimate


def ecc(pairs: PairSet) -> Tuple[Tensor, int]:
    """OpenCV ECC (``findTransformECC``, homography, 50 iterations, eps 1e-5, Gaussian 5) from identity.

    With ``ref`` as the template, the warp maps template pixels into the input: it is ``cur_homo_ref``, so
    ``ref_homo_cur`` is its inverse. Non-convergence (an OpenCV error) or a degenerate warp: identity,
    counted as a failure.
    """
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, ECC_ITERATIONS, ECC_EPS)
    out = torch.empty(len(pairs.ref_grey), 3, 3, dtype=torch.float64)
    failures = 0
    for i, (ref, cur) in enumerate(zip(pairs.ref_grey, pairs.cur_grey, strict=True)):
        warp = np.eye(3, dtype=np.float32)
        ok = True
        try:
            _, warp = cv2.findTransformECC(ref.astype(np.float32), cur.astype(np.float32), warp,
                                           cv2.MOTION_HOMOGRAPHY, criteria, None, ECC_GAUSS)
        except cv2.error:
            ok = False
        if ok and np.isfinite(warp).all() and abs(np.linalg.det(warp)) > 1e-12:
            out[i] = _pixel_to_norm(np.linalg.inv(warp.astype(np.float64)))
        else:
            failures += 1
            out[i] = torch.eye(3, dtype=torch.float64)
    return out, failures


def methods(net: LocalizationNet) -> Dict[str, Estimator]:
    return {
        "identity (no motion)": identity,
        "STN": stn(net, 0, False),
        "STN + 1 refine": stn(net, 1, False),
        "STN + LK": stn(net, 0, True),
        "STN + 1 refine + LK": stn(net, 1, True),
        "ORB+RANSAC": orb_ransac(),
        ORB_TUNED: orb_ransac(**ORB_SMALL_IMAGE),
        "ECC": ecc,
    }


def accuracy(estimate: Tensor, true: Tensor) -> Dict[str, float]:
    """Corner-error statistics (px at 160x120) and MSE3 of ``(N, 3, 3)`` normalised estimates."""
    error = corner_error_px(estimate, true)
    mse3 = ((homography_to_params(estimate) - homography_to_params(true)) ** 2).mean()
    return {"mean_px": float(error.mean()), "median_px": float(error.median()),
            "p90_px": float(torch.quantile(error, 0.9)), "mse3": float(mse3)}


def build_pairs(photos: List[Tensor], num: int, seed: int) -> Tuple[Tensor, Tensor, Tensor]:
    """``num`` clean pairs ``(N, 3, 120, 160)`` x2 and their true ``ref_homo_cur_norm`` ``(N, 3, 3)``."""
    dataset = RandomWarpPairs(photos, num, JitterRange(), photometric=None, grey=False, seed=seed)
    refs, curs, homos = [], [], []
    for start in range(0, num, BATCH):
        for ref, cur, homo in dataset.__getitems__(list(range(start, min(start + BATCH, num)))):
            refs.append(ref)
            curs.append(cur)
            homos.append(homo)
    return torch.stack(refs), torch.stack(curs), torch.stack(homos)


def sanity_pair(photo: Tensor, seed: int) -> Tuple[Tensor, Tensor, Tensor, str]:
    """One easy clean pair with a known motion: 1 deg rotation, 1 % zoom, (2.5, -1.5) px shift at 160x120."""
    angle, zoom, shift = math.radians(1.0), 1.01, (2.5, -1.5)
    cx, cy = (NET_WIDTH - 1) / 2.0, (NET_HEIGHT - 1) / 2.0
    cos, sin = zoom * math.cos(angle), zoom * math.sin(angle)
    pix = torch.tensor([[cos, -sin, cx - cos * cx + sin * cy + shift[0]],
                        [sin, cos, cy - sin * cx - cos * cy + shift[1]],
                        [0.0, 0.0, 1.0]], dtype=torch.float64)
    norm = pixel_to_normalized(pix[None], NET_HEIGHT, NET_WIDTH)[0].float()
    ref, cur = render_pair(photo, norm, torch.Generator().manual_seed(seed), margin=JitterRange().reach())
    return quantize(ref)[None], quantize(cur)[None], norm[None], "1 deg rotation, 1 % zoom, (2.5, -1.5) px shift"


def run(args: argparse.Namespace) -> Tuple[str, Dict]:
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    photos = load_photos(SKIMAGE_PHOTOS)
    net = load_localization(args.weights)
    weights = args.weights or DEFAULT_WEIGHTS
    estimators = methods(net)
    info = machine_info(args.threads)
    recorded = ", ".join(f"{k} {v:.4g}" for k, v in checkpoint_metrics(weights).items()) or "none"
    md: List[str] = ["# Alignment benchmark: STN vs ORB+RANSAC vs ECC", ""]
    md.append(f"{args.pairs} pairs per condition, 160x120, `JitterRange()` defaults, seed {args.seed}, "
              f"{len(photos)} scikit-image photos ({', '.join(SKIMAGE_PHOTOS)}). Weights `{weights}` "
              f"(recorded: {recorded}). Machine: {info['cpu']}, "
              f"{info['cores']} cores, {args.threads} threads; torch {info['torch']}, OpenCV {info['opencv']}; "
              f"{info['utc']}.")
    md.append("")

    # 1) direction check of every method on one easy pair
    ref, cur, true, motion = sanity_pair(photos[0], args.seed)
    easy = make_pairset(ref, cur, true)
    sanity_rows = []
    sanity: Dict[str, Dict[str, float]] = {}
    for name, estimate in estimators.items():
        homo, failed = estimate(easy)
        error = float(corner_error_px(homo, easy.ref_homo_cur_norm)[0])
        inverted = float(corner_error_px(torch.linalg.inv(homo), easy.ref_homo_cur_norm)[0])
        ok = error < 1.0 if name != "identity (no motion)" else None
        sanity[name] = {"corner_px": error, "inverted_px": inverted, "failed": failed}
        sanity_rows.append([name, error, inverted, "-" if ok is None else ("ok" if ok else "FAIL (> 1 px)")])
    md += [f"## Sanity check: one easy clean pair ({SKIMAGE_PHOTOS[0]}, {motion})", "",
           "Corner error of each estimate and of its inverse (what a wrong direction would give). ORB with "
           "OpenCV's default settings finds keypoints only in the centre of a 160x120 image, so its homography "
           "extrapolates poorly to the corners even when its matches are right; the small-image row runs the "
           "same code (same directions) with smaller patches.", "",
           markdown_table(["method", "corner error (px)", "inverse (px)", "< 1 px"], sanity_rows), ""]
    print("\n".join(md), flush=True)

    # 2) the benchmark
    start = time.perf_counter()
    ref, cur, true = build_pairs(photos, args.pairs, args.seed)
    sets: Dict[str, PairSet] = {}
    for k, condition in enumerate(CONDITIONS):
        generator = torch.Generator().manual_seed(args.seed * 1000 + k)
        sets[condition] = make_pairset(*degrade_pairs(ref, cur, condition, generator), true)
    print(f"(data: {4 * args.pairs} pairs in {time.perf_counter() - start:.1f} s)", flush=True)
    results: Dict[str, Dict] = {}
    for name, estimate in estimators.items():
        if name.startswith("STN"):
            estimate(PairSet(*(x[:BATCH] for x in sets["clean"])))  # warm-up (allocator, oneDNN kernels)
        totals: List[float] = []
        per_condition: Dict[str, Dict[str, float]] = {}
        for repeat in range(args.repeats):
            total = 0.0
            for condition in CONDITIONS:
                tic = time.perf_counter()
                homo, failed = estimate(sets[condition])
                total += time.perf_counter() - tic
                if repeat == 0:
                    per_condition[condition] = {**accuracy(homo, true.double()), "failures": failed}
            totals.append(total)
            if name.startswith("identity"):
                break
        seconds = statistics.median(totals)
        pairs_per_s = float("nan") if name.startswith("identity") else len(CONDITIONS) * args.pairs / seconds
        results[name] = {"conditions": per_condition, "pairs_per_s": pairs_per_s, "seconds": totals}
        summary = ", ".join(f"{c} {per_condition[c]['mean_px']:.3f}" for c in CONDITIONS)
        print(f"{name}: mean corner px {summary}; {pairs_per_s:.1f} pairs/s", flush=True)

    headers = ["method"] + [c.replace("_", " ") for c in CONDITIONS] + ["pairs/s"]
    rows = [[name] + [r["conditions"][c]["mean_px"] for c in CONDITIONS] + [r["pairs_per_s"]]
            for name, r in results.items()]
    md += ["## Mean corner error (px at 160x120) and throughput", "",
           f"Throughput: all {len(CONDITIONS)} x {args.pairs} pairs, estimation only (STN: batches of {BATCH}, "
           f"including grey conversion and standardisation), median of {args.repeats} runs.", "",
           markdown_table(headers, rows), ""]
    for condition in CONDITIONS:
        rows = [[name, *(r["conditions"][condition][k] for k in ("mean_px", "median_px", "p90_px", "mse3")),
                 r["conditions"][condition]["failures"]] for name, r in results.items()]
        md += [f"### {condition.replace('_', ' ')}", "",
               markdown_table(["method", "mean (px)", "median (px)", "p90 (px)", "MSE3", "failures"], rows,
                              digits=4 if condition == "clean" else 3), ""]

    md += ["## Targets", "",
           "STN mean corner error <= 1.0 px on clean; lower than ORB+RANSAC on dark and blurred (the issue's "
           "ORB_create(1000) defaults, and in brackets the small-image settings "
           f"{ORB_SMALL_IMAGE}); >= 500 pairs/s.", ""]
    orb = results["ORB+RANSAC"]["conditions"]
    tuned = results[ORB_TUNED]["conditions"]
    targets = []
    for name, r in results.items():
        if not name.startswith("STN"):
            continue
        c = r["conditions"]
        beats = [f"{_mark(c[k]['mean_px'] < orb[k]['mean_px'])} ({_mark(c[k]['mean_px'] < tuned[k]['mean_px'])})"
                 for k in ("dark", "blurred")]
        targets.append([name, c["clean"]["mean_px"], _mark(c["clean"]["mean_px"] <= 1.0), *beats,
                        r["pairs_per_s"], _mark(r["pairs_per_s"] >= 500.0)])
    md += [markdown_table(["variant", "clean (px)", "<= 1.0 px", "dark < ORB", "blurred < ORB", "pairs/s",
                           ">= 500 pairs/s"], targets), ""]
    data = {"settings": {"pairs": args.pairs, "seed": args.seed, "threads": args.threads, "weights": weights,
                         "photos": list(SKIMAGE_PHOTOS), "jitter": vars(JitterRange()), "batch": BATCH,
                         "repeats": args.repeats}, "machine": info, "sanity": sanity, "results": results}
    return "\n".join(md), data


def _mark(ok: bool) -> str:
    return "yes" if ok else "**no**"


def main(argv: Optional[List[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=1000, help="pairs per condition (1000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the pairs and the noise (0)")
    parser.add_argument("--weights", default=None, help="localisation weights (default: the shipped ones)")
    parser.add_argument("--threads", type=int, default=2, help="torch and OpenCV threads (2)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs; the median is reported (3)")
    parser.add_argument("--out", default=os.path.join(RESULTS_DIR, "alignment.md"), help="markdown report")
    args = parser.parse_args(argv)
    if args.pairs < 1 or args.repeats < 1 or args.threads < 1:
        parser.error("--pairs, --repeats and --threads must be >= 1")
    warnings.filterwarnings("ignore", category=UserWarning)
    markdown, data = run(args)
    json_path = write_report(markdown, data, args.out)
    print("\n" + markdown[markdown.index("## Mean corner error"):])
    print(f"\nwrote {args.out} and {json_path}")


if __name__ == "__main__":
    main()
