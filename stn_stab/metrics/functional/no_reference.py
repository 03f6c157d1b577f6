"""No-reference stabilisation metrics of Liu et al. (2013), "Bundled camera paths", functional form.

These are the cropping ratio, distortion value and stability score used by StabNet, DUT, DIFRINT and most
learning-based stabilisers (their evaluation code derives from DIFRINT's ``metrics.py``), plus the
interframe transformation fidelity (ITF). Homographies are fitted with OpenCV as in that code: SIFT (ORB
only when OpenCV lacks SIFT, or when asked for), brute-force 2-NN matching with Lowe's ratio 0.7, more than
10 good matches, ``cv2.findHomography`` RANSAC with a 5 px threshold and a fixed seed (``cv2.setRNGSeed(0)``
before each fit, so that a video scores the same on every run). The ``*_from_homographies`` /
``*_from_path`` functions hold the maths in plain differentiable torch (``torch.jit.script``-able); the
video-level functions add the (non-differentiable) OpenCV estimation in front.

Homographies are named after the frames they relate: ``out_homo_in`` maps pixel coordinates of an input
(unstable) frame to the output (stabilised) frame, ``x_out ~ out_homo_in @ x_in``; ``next_homo_cur`` maps
output frame ``t`` to output frame ``t + 1``.
"""

from typing import Dict, List, Optional, Tuple

import cv2
import numpy as np
import torch
from torch import Tensor
from torchmetrics.functional.image import peak_signal_noise_ratio

from stn_stab.metrics.functional._features import (
    RANSAC_REPROJ_THRESHOLD,
    HomographyEstimator,
    check_same_length,
    check_video,
    check_working_size,
    resize_gray,
    resize_matrix,
    to_full_resolution,
    to_gray_uint8,
    working_shape,
)
from stn_stab.metrics.functional.stab import low_frequency_energy_ratio


def _check_homographies(homographies: Tensor, name: str) -> None:
    if not homographies.is_floating_point():
        raise TypeError(f"{name} must be a floating point tensor, got {homographies.dtype}.")
    if homographies.dim() < 2 or homographies.shape[-1] != 3 or homographies.shape[-2] != 3:
        raise ValueError(f"{name} must have shape (..., 3, 3), got {list(homographies.shape)}.")


def _affine_part(homographies: Tensor) -> Tensor:
    """``(..., 2, 2)`` upper-left block of the homographies normalised so that ``H[2, 2] == 1``."""
    normalised = homographies / homographies[..., 2:3, 2:3]
    return normalised[..., :2, :2]


def cropping_ratio_from_homographies(out_homo_in: Tensor) -> Tensor:
    """Per-frame cropping ratio ``min(1, 1 / s)``, ``s = sqrt(|det A|)`` the scale of the affine part ``A``.

    An output that is the input zoomed by ``s`` (a centre crop to ``1 / s`` of the width and height, upscaled
    back) keeps a fraction ``1 / s`` of the field of view along each axis. The reference code
    (DIFRINT) reads ``s`` from the first row of ``A``; ``sqrt(|det A|)`` is the same for a similarity and is
    the geometric mean of the axis scales otherwise. Values are clipped to 1 per frame (an output showing
    more than the input, e.g. a zoom-out, does not count as better than no crop).

    Args:
        out_homo_in: ``(..., 3, 3)`` homographies from input to output frame pixels.

    Returns:
        ``(...)`` cropping ratios in ``(0, 1]``.
    """
    _check_homographies(out_homo_in, "out_homo_in")
    scale = torch.sqrt(torch.abs(torch.linalg.det(_affine_part(out_homo_in))))
    return torch.clamp(1.0 / scale, max=1.0)


def distortion_from_homographies(out_homo_in: Tensor) -> Tensor:
    """Per-frame distortion value: ratio of the smaller to the larger singular value of the affine part.

    Liu et al. and the reference code take the ratio of the two eigenvalues of the affine part ``A``. Those
    are complex as soon as ``A`` rotates, so we use its singular values (square roots of the eigenvalues of
    ``A^T A``): they equal the eigenvalue magnitudes for a symmetric ``A`` (e.g. an anisotropic scale), are
    insensitive to rotation, and give 1 for any similarity and ``0.8`` for a ``1.0 / 0.8`` axis scale.

    Args:
        out_homo_in: ``(..., 3, 3)`` homographies from input to output frame pixels.

    Returns:
        ``(...)`` distortion values in ``[0, 1]``, 1 = no anisotropic distortion.
    """
    _check_homographies(out_homo_in, "out_homo_in")
    singular_values = torch.linalg.svdvals(_affine_part(out_homo_in))  # descending
    return singular_values[..., 1] / singular_values[..., 0]


def camera_path_from_homographies(next_homo_cur: Tensor) -> Tensor:
    """Accumulate consecutive-frame homographies into a ``(tx, ty, angle)`` camera path.

    ``t_homo_0 = next_homo_cur[t - 1] @ ... @ next_homo_cur[0]`` maps frame 0 to frame ``t``; from it the
    path takes the translation ``(tx, ty)`` in pixels (``t_homo_0[:2, 2]`` after normalising ``[2, 2]`` to 1)
    and the true rotation angle ``atan2(h10, h00)`` in degrees, as the DIFRINT code does (copies that take
    ``atan(h10 / h11)``, ``atan2(h00, h10)`` or radians give other numbers for the same motion; the energy ratio
    only depends on the angle's shape over time, so radians vs degrees matters only through ``eps``). Frame 0
    gets the identity, so the path has one sample per frame. (DIFRINT multiplies the steps in the opposite
    order and has no frame-0 sample; for the near-translations between consecutive frames the scores barely
    differ.)

    Args:
        next_homo_cur: ``(T - 1, 3, 3)`` homographies from output frame ``t`` to frame ``t + 1``.

    Returns:
        ``(T, 3)`` path, columns ``tx`` (px), ``ty`` (px), ``angle`` (degrees).
    """
    _check_homographies(next_homo_cur, "next_homo_cur")
    if next_homo_cur.dim() != 3:
        raise ValueError(f"next_homo_cur must have shape (T - 1, 3, 3), got {list(next_homo_cur.shape)}.")
    rows, _ = accumulate_camera_path(next_homo_cur, torch.eye(3, dtype=next_homo_cur.dtype,
                                                             device=next_homo_cur.device))
    return rows


def accumulate_camera_path(next_homo_cur: Tensor, t_homo_0: Tensor, first: bool = True) -> Tuple[Tensor, Tensor]:
    """Path rows of :func:`camera_path_from_homographies`, one chunk of steps at a time (a streamed video).

    Args:
        next_homo_cur: ``(N, 3, 3)`` the next steps of the video.
        t_homo_0: ``(3, 3)`` the accumulated homography of the frame before the first step (the identity at
            the start of the video).
        first: also give the row of ``t_homo_0`` itself (the video's frame 0).

    Returns:
        ``(rows, t_homo_0)``: ``(N + first, 3)`` path rows and the accumulated homography of the last frame,
        to pass with the next chunk; the rows of all chunks concatenated equal the whole video's path.
    """
    accumulated: List[Tensor] = [t_homo_0] if first else []
    for step in range(next_homo_cur.shape[0]):
        t_homo_0 = next_homo_cur[step] @ t_homo_0
        t_homo_0 = t_homo_0 / t_homo_0[2, 2]
        accumulated.append(t_homo_0)
    if not accumulated:
        return next_homo_cur.new_zeros((0, 3)), t_homo_0
    homographies = torch.stack(accumulated)
    angle = torch.rad2deg(torch.atan2(homographies[:, 1, 0], homographies[:, 0, 0]))
    return torch.stack([homographies[:, 0, 2], homographies[:, 1, 2], angle], dim=-1), t_homo_0


def stability_score_from_path(path: Tensor, num_low: int = 5, eps: float = 1e-6) -> Dict[str, Tensor]:
    """Stability scores of a ``(tx, ty, angle)`` path: low-frequency energy fractions, higher = more stable.

    Each 1-D signal is scored with :func:`~stn_stab.metrics.functional.stab.low_frequency_energy_ratio`:
    energy of frequencies 1..5, i.e. the "2nd to 6th" with DC excluded, over the non-DC one-sided spectrum.
    As in the DIFRINT code, from which the deep-stabilisation papers' numbers come, the translation signal
    is the magnitude ``sqrt(tx^2 + ty^2)`` of the accumulated translation and the rotation signal the
    accumulated angle. Two video scores are reported: ``stability``, the minimum of the translation and
    rotation scores (Liu et al. 2013), and ``stability_mean``, their mean (the "Avg" of DIFRINT-derived
    tables). ``translation_x`` / ``translation_y`` score ``tx`` and ``ty`` separately, a diagnostic that a
    pan along one axis cannot mask (the magnitude of a large pan in x hides shake in y).

    Args:
        path: ``(T, 3)`` path from :func:`camera_path_from_homographies`, ``T >= 3``.
        num_low: number of low frequencies.
        eps: energy regulariser (px^2 for translation, deg^2 for rotation); motion far below ``sqrt(eps)``
            counts as perfectly stable.

    Returns:
        Dict of scalar tensors in ``(0, 1]``: ``stability`` (min of translation and rotation),
        ``stability_mean`` (their mean), ``translation``, ``rotation``, ``translation_x``, ``translation_y``.
        Differentiable in ``path``.
    """
    if not path.is_floating_point():
        raise TypeError(f"path must be a floating point tensor, got {path.dtype}.")
    if path.dim() != 2 or path.shape[-1] != 3:
        raise ValueError(f"path must have shape (T, 3), got {list(path.shape)}.")
    # vector_norm's gradient is 0 at the origin (frame 0 of the path), where sqrt's would be NaN.
    magnitude = torch.linalg.vector_norm(path[:, :2], dim=-1)
    signals = torch.stack([magnitude, path[:, 2], path[:, 0], path[:, 1]], dim=-1)
    ratios = low_frequency_energy_ratio(signals, num_low=num_low, eps=eps)
    translation = ratios[0]
    rotation = ratios[1]
    return {
        "stability": torch.minimum(translation, rotation),
        "stability_mean": 0.5 * (translation + rotation),
        "translation": translation,
        "rotation": rotation,
        "translation_x": ratios[2],
        "translation_y": ratios[3],
    }


class WorkingFeatures:
    """Features of grey frames at a working resolution, and homographies between them in full-frame pixels.

    A frame of ``(H, W)`` pixels is shrunk to ``(h, w)`` (:func:`working_shape` of its own size, or a size
    given, e.g. the input's for an output compared with it), described there
    (:class:`~stn_stab.metrics.functional._features.HomographyEstimator`), and a fit between two described
    frames is mapped back to the pixels of the full frames (:func:`to_full_resolution`), so that every
    quantity computed from it is in full-frame units. ``working_size=None`` describes the frames as they are.

    Args:
        detector: ``"sift"``, ``"orb"`` or ``"auto"``.
        ransac_reproj_threshold: RANSAC inlier threshold in working pixels.
        working_size: long side of the working resolution in pixels, ``None`` for full resolution.
    """

    def __init__(self, detector: str = "auto", ransac_reproj_threshold: float = RANSAC_REPROJ_THRESHOLD,
                 working_size: Optional[int] = None) -> None:
        check_working_size(working_size)
        self.estimator = HomographyEstimator(detector, ransac_reproj_threshold)
        self.working_size = working_size

    def describe(self, gray: np.ndarray, size: Optional[Tuple[int, int]] = None,
                 full_size: Optional[Tuple[int, int]] = None) -> "DescribedFrame":
        """Describe an ``(H, W)`` uint8 frame, first resized to ``size`` ``(h, w)`` (default: its working
        shape). ``full_size`` ``(H', W')`` is the frame whose pixels the fits are given in (default ``(H, W)``;
        the input's size for an output brought to the input's size, as the reference code does)."""
        full = full_size if full_size is not None else (gray.shape[0], gray.shape[1])
        small = size if size is not None else working_shape(full[0], full[1], self.working_size)
        points, descriptors = self.estimator.describe(resize_gray(gray, small[0], small[1]))
        return DescribedFrame(points, descriptors, resize_matrix(full[0], full[1], small[0], small[1]))

    def fit(self, src: "DescribedFrame", dst: "DescribedFrame") -> Optional[np.ndarray]:
        """``dst_homo_src`` in full-frame pixels (3x3 float64, ``[2, 2] == 1``), or ``None``."""
        small = self.estimator.fit((src.points, src.descriptors), (dst.points, dst.descriptors))
        if small is None:
            return None
        if np.array_equal(src.small_homo_full, np.eye(3)) and np.array_equal(dst.small_homo_full, np.eye(3)):
            return small
        full = to_full_resolution(small, src.small_homo_full, dst.small_homo_full)
        return full if np.isfinite(full).all() else None


class DescribedFrame:
    """Keypoints ``(N, 2)`` float32 and descriptors of a frame at its working resolution, and the
    ``small_homo_full`` map (:func:`resize_matrix`) from its full-frame pixels to the working ones."""

    __slots__ = ("points", "descriptors", "small_homo_full")

    def __init__(self, points: np.ndarray, descriptors: Optional[np.ndarray], small_homo_full: np.ndarray) -> None:
        self.points = points
        self.descriptors = descriptors
        self.small_homo_full = small_homo_full


def estimate_homographies(
    unstable: Tensor,
    stabilized: Tensor,
    detector: str = "auto",
    ransac_reproj_threshold: float = RANSAC_REPROJ_THRESHOLD,
    working_size: Optional[int] = None,
) -> Tuple[Tensor, Tensor]:
    """Fit ``out_homo_in`` for every frame pair of an unstable input and its stabilised output.

    When the output frames do not have the input's size they are first resized to it (bilinear), as the
    reference code does, so a cropped output shows up as a zoom. With ``working_size`` both are described
    at the input's working shape (the output resized straight to it) and the fits are given in full input
    pixels (:class:`WorkingFeatures`).

    Args:
        unstable: ``(T, C, H, W)`` float input video in ``[0, 1]``.
        stabilized: ``(T, C, H', W')`` float output video in ``[0, 1]``.
        detector: ``"sift"``, ``"orb"`` or ``"auto"``.
        ransac_reproj_threshold: RANSAC inlier threshold in (working) pixels (5, as in the DIFRINT / StabNet
            code).
        working_size: long side of the working resolution, ``None`` (default) for full resolution.

    Returns:
        ``(out_homo_in, valid)``: ``(T, 3, 3)`` float64 homographies (identity where the fit failed) and a
        ``(T,)`` bool mask of successful fits, on the CPU.
    """
    check_video(unstable, "unstable")
    check_video(stabilized, "stabilized")
    check_same_length(unstable, stabilized, "unstable", "stabilized")
    features = WorkingFeatures(detector, ransac_reproj_threshold, working_size)
    height, width = unstable.shape[-2], unstable.shape[-1]
    small = working_shape(height, width, working_size)
    homographies = np.tile(np.eye(3), (unstable.shape[0], 1, 1))
    valid = np.zeros(unstable.shape[0], dtype=bool)
    for index in range(unstable.shape[0]):
        out_homo_in = features.fit(features.describe(to_gray_uint8(unstable[index])),
                                   describe_output_as_input(features, to_gray_uint8(stabilized[index]),
                                                            (height, width), small))
        if out_homo_in is not None:
            homographies[index] = out_homo_in
            valid[index] = True
    return torch.from_numpy(homographies), torch.from_numpy(valid)


def describe_output_as_input(features: WorkingFeatures, out_gray: np.ndarray, input_size: Tuple[int, int],
                             input_small: Tuple[int, int]) -> DescribedFrame:
    """An output frame described for its fit against the input: brought to the input's size first
    (bilinear, as the reference code does) at full resolution, straight to the input's working shape
    otherwise; the fit is then in the input's full pixels."""
    if input_small == input_size and out_gray.shape != input_size:
        out_gray = cv2.resize(out_gray, (input_size[1], input_size[0]), interpolation=cv2.INTER_LINEAR)
    return features.describe(out_gray, input_small, input_size)


def estimate_consecutive_homographies(
    video: Tensor, detector: str = "auto", ransac_reproj_threshold: float = RANSAC_REPROJ_THRESHOLD,
    working_size: Optional[int] = None,
) -> Tuple[Tensor, Tensor]:
    """Fit ``next_homo_cur`` between every pair of consecutive frames of a video.

    Args:
        video: ``(T, C, H, W)`` float video in ``[0, 1]``.
        detector: ``"sift"``, ``"orb"`` or ``"auto"``.
        ransac_reproj_threshold: RANSAC inlier threshold in (working) pixels (5, as in the DIFRINT / StabNet
            code).
        working_size: long side of the working resolution, ``None`` (default) for full resolution; the fits
            are given in full-frame pixels either way (:class:`WorkingFeatures`).

    Returns:
        ``(next_homo_cur, valid)``: ``(T - 1, 3, 3)`` float64 homographies (identity where the fit failed,
        i.e. such a step counts as no motion) and a ``(T - 1,)`` bool mask, on the CPU.
    """
    check_video(video, "video")
    features = WorkingFeatures(detector, ransac_reproj_threshold, working_size)
    num_pairs = video.shape[0] - 1
    homographies = np.tile(np.eye(3), (max(num_pairs, 0), 1, 1))
    valid = np.zeros(max(num_pairs, 0), dtype=bool)
    current = features.describe(to_gray_uint8(video[0]))
    for index in range(num_pairs):
        following = features.describe(to_gray_uint8(video[index + 1]))
        next_homo_cur = features.fit(current, following)
        if next_homo_cur is not None:
            homographies[index] = next_homo_cur
            valid[index] = True
        current = following
    return torch.from_numpy(homographies), torch.from_numpy(valid)


def _masked_mean_min(values: Tensor, valid: Tensor) -> Tuple[Tensor, Tensor]:
    """Mean and min of ``values[valid]`` (NaN when nothing is valid)."""
    kept = values[valid]
    if kept.numel() == 0:
        nan = torch.full((), float("nan"), dtype=values.dtype, device=values.device)
        return nan, nan
    return kept.mean(), kept.min()


def cropping_ratio(
    stabilized: Tensor,
    unstable: Tensor,
    detector: str = "auto",
    ransac_reproj_threshold: float = RANSAC_REPROJ_THRESHOLD,
) -> Dict[str, Tensor]:
    """Cropping ratio of a stabilised video against its unstable input (Liu et al. 2013).

    Per frame :func:`cropping_ratio_from_homographies` of the fitted ``out_homo_in`` (see
    :func:`estimate_homographies`); the video value is the mean over the frames with a successful fit (as
    DIFRINT reports first), and the minimum is returned too. Range ``(0, 1]``, 1 = no crop.

    Args:
        stabilized: ``(T, C, H', W')`` float output video in ``[0, 1]``.
        unstable: ``(T, C, H, W)`` float input video in ``[0, 1]``.
        detector: ``"sift"``, ``"orb"`` or ``"auto"``.
        ransac_reproj_threshold: RANSAC inlier threshold in pixels (5, as in the DIFRINT / StabNet code).

    Returns:
        Dict of scalar tensors: ``cropping_ratio`` (mean), ``cropping_ratio_min``, ``num_failed`` (int64,
        frames whose homography could not be fitted and were left out).
    """
    out_homo_in, valid = estimate_homographies(unstable, stabilized, detector, ransac_reproj_threshold)
    mean, minimum = _masked_mean_min(cropping_ratio_from_homographies(out_homo_in), valid)
    return {
        "cropping_ratio": mean.to(stabilized.device, stabilized.dtype),
        "cropping_ratio_min": minimum.to(stabilized.device, stabilized.dtype),
        "num_failed": (~valid).sum().to(stabilized.device),
    }


def distortion_value(
    stabilized: Tensor,
    unstable: Tensor,
    detector: str = "auto",
    ransac_reproj_threshold: float = RANSAC_REPROJ_THRESHOLD,
) -> Dict[str, Tensor]:
    """Distortion value of a stabilised video against its unstable input (Liu et al. 2013).

    Per frame :func:`distortion_from_homographies` of the fitted ``out_homo_in``; the video value is the
    minimum (worst frame) over frames with a successful fit, as in the standard definition; the mean is
    returned too. Range ``[0, 1]``, 1 = no distortion.

    Args:
        stabilized: ``(T, C, H', W')`` float output video in ``[0, 1]``.
        unstable: ``(T, C, H, W)`` float input video in ``[0, 1]``.
        detector: ``"sift"``, ``"orb"`` or ``"auto"``.
        ransac_reproj_threshold: RANSAC inlier threshold in pixels (5, as in the DIFRINT / StabNet code).

    Returns:
        Dict of scalar tensors: ``distortion`` (min), ``distortion_mean``, ``num_failed`` (int64).
    """
    out_homo_in, valid = estimate_homographies(unstable, stabilized, detector, ransac_reproj_threshold)
    mean, minimum = _masked_mean_min(distortion_from_homographies(out_homo_in), valid)
    return {
        "distortion": minimum.to(stabilized.device, stabilized.dtype),
        "distortion_mean": mean.to(stabilized.device, stabilized.dtype),
        "num_failed": (~valid).sum().to(stabilized.device),
    }


def stability_score(
    stabilized: Tensor,
    num_low: int = 5,
    eps: float = 1e-6,
    detector: str = "auto",
    ransac_reproj_threshold: float = RANSAC_REPROJ_THRESHOLD,
) -> Dict[str, Tensor]:
    """Stability score of a stabilised video (Liu et al. 2013); needs only the output.

    Homographies between consecutive output frames (:func:`estimate_consecutive_homographies`) are
    accumulated into a translation / rotation path (:func:`camera_path_from_homographies`) and scored in the
    frequency domain (:func:`stability_score_from_path`). Range ``(0, 1]``, higher = more stable. The
    number of frames must be at least 3, and with fewer than ``2 * num_low + 1`` frames every non-DC
    frequency is "low" and all scores are 1, so use long enough videos (the literature uses whole clips).

    Args:
        stabilized: ``(T, C, H, W)`` float output video in ``[0, 1]``, ``T >= 3``.
        num_low: number of low frequencies.
        eps: energy regulariser, see :func:`stability_score_from_path`.
        detector: ``"sift"``, ``"orb"`` or ``"auto"``.
        ransac_reproj_threshold: RANSAC inlier threshold in pixels (5, as in the DIFRINT / StabNet code).

    Returns:
        The dict of :func:`stability_score_from_path` plus ``num_failed`` (int64, consecutive pairs whose
        homography could not be fitted and were taken as the identity).
    """
    check_video(stabilized, "stabilized")
    if stabilized.shape[0] < 3:
        raise ValueError(f"stability_score needs at least 3 frames, got {stabilized.shape[0]}.")
    next_homo_cur, valid = estimate_consecutive_homographies(stabilized, detector, ransac_reproj_threshold)
    scores = stability_score_from_path(camera_path_from_homographies(next_homo_cur), num_low=num_low, eps=eps)
    out = {key: value.to(stabilized.device, stabilized.dtype) for key, value in scores.items()}
    out["num_failed"] = (~valid).sum().to(stabilized.device)
    return out


def interframe_psnr(video: Tensor) -> Tensor:
    """PSNR (dB, data range 1) between each frame and the next one.

    Args:
        video: ``(T, C, H, W)`` float video in ``[0, 1]``.

    Returns:
        ``(T - 1,)`` tensor (differentiable); ``+inf`` for identical consecutive frames.
    """
    check_video(video, "video")
    if video.shape[0] < 2:
        return video.new_zeros(0)
    return peak_signal_noise_ratio(video[1:], video[:-1], data_range=1.0, reduction="none", dim=(1, 2, 3))


def interframe_transformation_fidelity(stabilized: Tensor) -> Tensor:
    """Interframe transformation fidelity: mean PSNR between consecutive output frames (higher = steadier).

    Args:
        stabilized: ``(T, C, H, W)`` float video in ``[0, 1]``, ``T >= 2``.

    Returns:
        Scalar tensor in dB (differentiable); ``+inf`` if any two consecutive frames are identical.
    """
    check_video(stabilized, "stabilized")
    if stabilized.shape[0] < 2:
        raise ValueError("interframe_transformation_fidelity needs at least 2 frames, "
                         f"got {stabilized.shape[0]}.")
    return interframe_psnr(stabilized).mean()
