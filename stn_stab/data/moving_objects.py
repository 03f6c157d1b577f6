r"""Shaken clips with a known camera motion and objects that move on their own: a video motion benchmark's data.

A motion estimator for stabilisation must follow the camera (the dominant motion of the background), not the
content that moves by itself. Warped copies of one still image cannot tell the two apart; these clips can:

* :func:`near_still_shake` - the camera path of a hand-held, nearly still shot: a slow eased tilt (smoothstep,
  at most ``tilt_px_per_frame`` at its fastest) plus EWMA-smoothed jitter (:func:`stn_stab.data.jitter.
  random_shake_path`), as ``shaky_homo_stable`` pixel homographies ``(T, 3, 3)``;
* :func:`render_moving_objects_video` - a procedural :func:`stn_stab.data.procedural.dead_leaves` background
  filmed by that camera, with ``num_objects`` textured objects covering ``coverage`` of the frame that stay
  still in some stretches and move on their own in others. It returns the frames, the camera's true
  ``prev_homo_cur`` and the objects' mask per frame;
* :func:`shake_clip` - the same camera shake applied to the frames of any (nearly still) clip, with the
  shake's ``prev_homo_cur`` (exact only where the clip's own camera does not move).

Conventions: ``frame_homo_canvas[t]`` maps canvas (scene) pixels to pixels of frame ``t``; ``prev_homo_cur[t]``
maps pixels of frame ``t + 1`` to frame ``t`` (``x_t ~ prev_homo_cur[t] x_{t+1}``), for ``t < T - 1``.
"""

import math
from typing import List, NamedTuple, Tuple

import torch
from kornia.geometry.transform import warp_perspective
from torch import Tensor

from stn_stab.data.jitter import random_shake_path, shake_to_homography
from stn_stab.data.procedural import dead_leaves, fractal_noise
from stn_stab.data.synthetic_video import crop_window

__all__ = ["MovingObjectsClip", "ShakenClip", "near_still_shake", "render_moving_objects_video", "shake_clip",
           "motion_from_frame_homo_canvas", "object_pixel_share"]


class MovingObjectsClip(NamedTuple):
    """A procedural clip with independently moving objects and its true camera motion.

    Attributes:
        frames: ``(T, 3, H, W)`` RGB in ``[0, 1]``.
        prev_homo_cur: ``(T - 1, 3, 3)`` float64, the camera's (background's) inter-frame motion.
        frame_homo_canvas: ``(T, 3, 3)`` float64, canvas pixels to frame pixels.
        object_mask: ``(T, 1, H, W)`` the objects' opacity in each frame (1 on an object).
        moving: ``(T - 1,)`` bool, whether any object moves relative to the background between ``t`` and
            ``t + 1``.
    """

    frames: Tensor
    prev_homo_cur: Tensor
    frame_homo_canvas: Tensor
    object_mask: Tensor
    moving: Tensor


class ShakenClip(NamedTuple):
    """A clip shaken by :func:`shake_clip`.

    Attributes:
        frames: ``(T, C, h, w)`` shaken frames, centre-cropped so that no black border shows.
        prev_homo_cur: ``(T - 1, 3, 3)`` float64, the shake's inter-frame motion in the cropped frames' pixels.
        shaky_homo_stable: ``(T, 3, 3)`` float64, the shake in the cropped frames' pixels.
    """

    frames: Tensor
    prev_homo_cur: Tensor
    shaky_homo_stable: Tensor


def motion_from_frame_homo_canvas(frame_homo_canvas: Tensor) -> Tensor:
    """``prev_homo_cur`` ``(T - 1, 3, 3)`` of a camera path ``frame_homo_canvas`` ``(T, 3, 3)``, normalised ``h33 = 1``.

    ``x_t = F_t X`` and ``x_{t+1} = F_{t+1} X`` for a scene point ``X``, so ``x_t = F_t F_{t+1}^{-1} x_{t+1}``.
    """
    if frame_homo_canvas.dim() != 3 or frame_homo_canvas.shape[-2:] != (3, 3) or frame_homo_canvas.shape[0] < 1:
        raise ValueError(f"frame_homo_canvas must have shape (T, 3, 3), got {list(frame_homo_canvas.shape)}")
    out = frame_homo_canvas[:-1] @ torch.linalg.inv(frame_homo_canvas[1:])
    return out / out[:, 2:3, 2:3]


def _smoothstep(x: Tensor) -> Tensor:
    x = x.clamp(0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def near_still_shake(num_frames: int, height: int, width: int, generator: torch.Generator,
                     tilt_px_per_frame: float = 0.5, max_angle_deg: float = 0.3, max_shift_frac: float = 0.008,
                     max_log_scale: float = 0.003, smoothing_alpha: float = 0.5) -> Tensor:
    """The shake of a nearly still hand-held camera: a slow eased tilt plus smoothed jitter.

    The tilt moves the view vertically along a smoothstep over the whole clip (direction drawn at random);
    its speed peaks at ``tilt_px_per_frame`` in the middle and is 0 at both ends. The jitter is
    :func:`stn_stab.data.jitter.random_shake_path` with the given bounds (a similarity about the centre).

    Args:
        num_frames: frames ``T``.
        height: frame height ``H`` in pixels.
        width: frame width ``W`` in pixels.
        generator: the source of randomness (CPU).
        tilt_px_per_frame: the tilt's largest speed in pixels per frame (>= 0).
        max_angle_deg: jitter's largest rotation, degrees.
        max_shift_frac: jitter's largest shift as a fraction of the width (x) and height (y).
        max_log_scale: jitter's largest log zoom.
        smoothing_alpha: EWMA weight of the jitter (see :func:`random_shake_path`).

    Returns:
        ``(T, 3, 3)`` float64 ``shaky_homo_stable``: maps stable-frame pixels to shaken-frame pixels.
    """
    if num_frames < 2:
        raise ValueError(f"num_frames must be >= 2, got {num_frames}")
    if tilt_px_per_frame < 0.0 or not math.isfinite(tilt_px_per_frame):
        raise ValueError(f"tilt_px_per_frame must be a finite number >= 0, got {tilt_px_per_frame}")
    shake = random_shake_path(num_frames, generator, max_angle_deg, max_shift_frac, max_log_scale,
                              smoothing_alpha, dtype=torch.float64)
    sign = 1.0 if float(torch.rand([1], generator=generator).item()) < 0.5 else -1.0
    # smoothstep's largest slope is 1.5 / (T - 1) per frame: the total tilt that gives the peak speed asked for
    total = tilt_px_per_frame * (num_frames - 1) / 1.5
    t = torch.arange(num_frames, dtype=torch.float64)
    tilt = sign * total * _smoothstep(t / (num_frames - 1))
    homo = shake_to_homography(shake, height, width)
    shift = torch.eye(3, dtype=torch.float64).repeat(num_frames, 1, 1)
    shift[:, 1, 2] = tilt
    return homo @ shift


def _activity(num_frames: int, stretches: int, generator: torch.Generator) -> Tensor:
    """``(T,)`` in ``[0, 1]``: how fast an object moves at each frame; ``stretches`` eased windows of motion."""
    activity = torch.zeros(num_frames, dtype=torch.float64)
    t = torch.arange(num_frames, dtype=torch.float64)
    for _ in range(stretches):
        length = max(4.0, float(torch.empty(1, dtype=torch.float64).uniform_(0.15, 0.35, generator=generator))
                     * num_frames)
        start = float(torch.rand([1], generator=generator, dtype=torch.float64)) * max(num_frames - length, 1.0)
        x = (t - start) / length
        window = torch.where((x > 0) & (x < 1), torch.sin(math.pi * x.clamp(0.0, 1.0)) ** 2, torch.zeros_like(x))
        activity = torch.maximum(activity, window)
    return activity


def render_moving_objects_video(num_frames: int, height: int, width: int, generator: torch.Generator,
                                coverage: float = 0.2, num_objects: int = 3, object_speed_px: float = 4.0,
                                stretches: int = 2, low_texture: bool = False, tilt_px_per_frame: float = 0.5,
                                max_angle_deg: float = 0.3, max_shift_frac: float = 0.008,
                                max_log_scale: float = 0.003, smoothing_alpha: float = 0.5,
                                dtype: torch.dtype = torch.float32, chunk_size: int = 16) -> MovingObjectsClip:
    """A nearly still, shaken camera over a procedural scene in which objects move on their own.

    The background is a :func:`stn_stab.data.procedural.dead_leaves` canvas (or, with ``low_texture``, a faint
    smooth :func:`stn_stab.data.procedural.fractal_noise` field) filmed through :func:`near_still_shake`. The
    ``num_objects`` objects are squares of high-contrast dead-leaves texture, together covering about
    ``coverage`` of the frame; each sits still on the background except in ``stretches`` eased windows where
    it moves on its own smooth path, at up to ``object_speed_px`` pixels per frame, and turns.

    Args:
        num_frames: frames ``T`` (>= 2).
        height: frame height ``H``.
        width: frame width ``W``.
        generator: the source of randomness (CPU).
        coverage: the objects' total area as a fraction of the frame, in ``[0, 0.6]``.
        num_objects: number of objects (>= 0; 0 gives a clip with the camera motion only).
        object_speed_px: an object's largest speed relative to the background, pixels per frame.
        stretches: windows of independent motion per object.
        low_texture: a faint, smooth background instead of dead leaves (the objects keep their texture).
        tilt_px_per_frame: see :func:`near_still_shake` (and the jitter bounds after it).
        max_angle_deg: see :func:`near_still_shake`.
        max_shift_frac: see :func:`near_still_shake`.
        max_log_scale: see :func:`near_still_shake`.
        smoothing_alpha: see :func:`near_still_shake`.
        dtype: dtype of the frames.
        chunk_size: frames rendered at a time.

    Returns:
        :class:`MovingObjectsClip`.
    """
    if not 0.0 <= coverage <= 0.6:
        raise ValueError(f"coverage must be in [0, 0.6], got {coverage}")
    if num_objects < 0 or stretches < 0 or chunk_size < 1:
        raise ValueError(f"num_objects and stretches must be >= 0 and chunk_size >= 1, got {num_objects}, "
                         f"{stretches}, {chunk_size}")
    if height < 16 or width < 16:
        raise ValueError(f"frames must be at least 16x16, got {width}x{height}")
    shaky_homo_stable = near_still_shake(num_frames, height, width, generator, tilt_px_per_frame, max_angle_deg,
                                         max_shift_frac, max_log_scale, smoothing_alpha)
    # canvas: the frame plus a margin that the shake's reach can never leave
    corners = torch.tensor([[0.0, 0.0, 1.0], [width - 1.0, 0.0, 1.0], [width - 1.0, height - 1.0, 1.0],
                            [0.0, height - 1.0, 1.0]], dtype=torch.float64)
    mapped = torch.einsum("tij,kj->tki", torch.linalg.inv(shaky_homo_stable), corners)
    xy = mapped[..., :2] / mapped[..., 2:3]
    reach = float(torch.maximum((-xy).amax(), (xy - torch.tensor([width - 1.0, height - 1.0],
                                                                  dtype=torch.float64)).amax()).clamp_min(0.0))
    pad = int(math.ceil(reach)) + 4
    canvas_h, canvas_w = height + 2 * pad, width + 2 * pad
    if low_texture:
        field = fractal_noise(canvas_h, canvas_w, generator, spectral_exponent=3.0, dtype=dtype)[0]
        grey = 0.5 + 0.04 * field
        tint = torch.tensor([1.0, 0.97, 0.92], dtype=dtype)[:, None, None]
        canvas = (grey[None] * tint).clamp(0.0, 1.0)
    else:
        canvas = dead_leaves(canvas_h, canvas_w, generator, texture_strength=0.2, dtype=dtype)
    canvas_homo_stable = torch.eye(3, dtype=torch.float64)
    canvas_homo_stable[0, 2] = pad
    canvas_homo_stable[1, 2] = pad
    frame_homo_canvas = shaky_homo_stable @ torch.linalg.inv(canvas_homo_stable)

    sprites: List[Tensor] = []
    canvas_homo_sprites: List[Tensor] = []
    moving = torch.zeros(max(num_frames - 1, 0), dtype=torch.bool)
    side = int(round(math.sqrt(max(coverage, 0.0) * height * width / max(num_objects, 1))))
    side = max(4, min(side, min(height, width) - 2))
    for i in range(num_objects if coverage > 0.0 else 0):
        rgb = dead_leaves(side, side, generator, n_shapes=40, min_radius_frac=0.05, texture_strength=0.3,
                          dtype=dtype)
        sprites.append(torch.cat([rgb, torch.ones_like(rgb[:1])], 0))
        activity = _activity(num_frames, stretches, generator)
        # "motion time" advances only while the object moves, so its path pauses (stuck to the background)
        tau = torch.cumsum(torch.cat([torch.zeros(1, dtype=torch.float64), activity[1:]]), 0)
        draws = torch.rand([6], generator=generator, dtype=torch.float64)
        # the object's home spreads the objects over the frame; it stays inside the frame on its path
        home_x = pad + (0.2 + 0.6 * (i + 0.5) / num_objects) * (width - 1)
        home_y = pad + (0.3 + 0.4 * float(draws[0])) * (height - 1)
        room_x = max(0.5 * (width - side) - abs(home_x - pad - 0.5 * (width - 1)) - 2.0, 0.0)
        room_y = max(0.5 * (height - side) - abs(home_y - pad - 0.5 * (height - 1)) - 2.0, 0.0)
        amp_x, amp_y = 0.8 * room_x, 0.8 * room_y
        # angular speeds so that the fastest point of the path goes object_speed_px per frame
        omega_x = object_speed_px / max(amp_x, 1.0) * (0.6 + 0.4 * float(draws[1]))
        omega_y = object_speed_px / max(amp_y, 1.0) * (0.6 + 0.4 * float(draws[2]))
        phase_x = 2.0 * math.pi * float(draws[3])
        phase_y = 2.0 * math.pi * float(draws[4])
        spin = (float(draws[5]) - 0.5) * 0.02
        pos_x = home_x + amp_x * (torch.sin(omega_x * tau + phase_x) - math.sin(phase_x))
        pos_y = home_y + amp_y * (torch.sin(omega_y * tau + phase_y) - math.sin(phase_y))
        angle = spin * tau
        half = (side - 1) / 2.0
        c, s = torch.cos(angle), torch.sin(angle)
        homo = torch.zeros(num_frames, 3, 3, dtype=torch.float64)
        homo[:, 0, 0], homo[:, 0, 1] = c, -s
        homo[:, 1, 0], homo[:, 1, 1] = s, c
        homo[:, 0, 2] = pos_x - c * half + s * half
        homo[:, 1, 2] = pos_y - s * half - c * half
        homo[:, 2, 2] = 1.0
        canvas_homo_sprites.append(homo)
        moving |= activity[1:] > 1e-6

    frames: List[Tensor] = []
    masks: List[Tensor] = []
    for start in range(0, num_frames, chunk_size):
        stop = min(start + chunk_size, num_frames)
        count = stop - start
        homo = frame_homo_canvas[start:stop].to(dtype)
        frame = warp_perspective(canvas[None].expand(count, -1, -1, -1), homo, (height, width), mode="bilinear",
                                 padding_mode="border", align_corners=True)
        mask = torch.zeros(count, 1, height, width, dtype=dtype)
        for sprite, canvas_homo_sprite in zip(sprites, canvas_homo_sprites, strict=True):
            rgba = warp_perspective(sprite[None].expand(count, -1, -1, -1),
                                    (frame_homo_canvas[start:stop] @ canvas_homo_sprite[start:stop]).to(dtype),
                                    (height, width), mode="bilinear", padding_mode="zeros", align_corners=True)
            alpha = rgba[:, 3:4]
            frame = frame * (1.0 - alpha) + rgba[:, :3] * alpha
            mask = torch.maximum(mask, alpha)
        frames.append(frame.clamp(0.0, 1.0))
        masks.append(mask)
    return MovingObjectsClip(torch.cat(frames, 0), motion_from_frame_homo_canvas(frame_homo_canvas),
                             frame_homo_canvas, torch.cat(masks, 0), moving)


def _to_cropped(homo: Tensor, top: int, left: int) -> Tensor:
    shift = torch.eye(3, dtype=homo.dtype)
    shift[0, 2], shift[1, 2] = -float(left), -float(top)
    back = torch.eye(3, dtype=homo.dtype)
    back[0, 2], back[1, 2] = float(left), float(top)
    return shift @ homo @ back


def shake_clip(frames: Tensor, shaky_homo_stable: Tensor, crop_ratio: float) -> ShakenClip:
    """Shake a clip by known homographies and crop it so no black border shows.

    The true inter-frame motion of the result is ``S_t G_t S_{t+1}^{-1}`` with ``G_t`` the clip's own camera
    motion; this returns it with ``G_t = I``, exact for a still camera. A moving source camera adds its own
    motion to every estimator's error alike.

    Args:
        frames: ``(T, C, H, W)`` float frames.
        shaky_homo_stable: ``(T, 3, 3)`` the shake in full-frame pixels (e.g. :func:`near_still_shake`).
        crop_ratio: fraction of each dimension cropped away (see
            :func:`stn_stab.data.synthetic_video.crop_window`).

    Returns:
        :class:`ShakenClip`, its homographies in the cropped frames' pixels.
    """
    if frames.dim() != 4 or shaky_homo_stable.shape != (frames.shape[0], 3, 3):
        raise ValueError(f"frames must be (T, C, H, W) and shaky_homo_stable (T, 3, 3), got "
                         f"{list(frames.shape)} and {list(shaky_homo_stable.shape)}")
    height, width = frames.shape[-2], frames.shape[-1]
    top, left, out_h, out_w = crop_window(height, width, crop_ratio)
    shaken = warp_perspective(frames, shaky_homo_stable.to(frames.dtype), (height, width), mode="bilinear",
                              padding_mode="zeros", align_corners=True)
    cropped = _to_cropped(shaky_homo_stable.double(), top, left)
    prev_homo_cur = cropped[:-1] @ torch.linalg.inv(cropped[1:])
    return ShakenClip(shaken[..., top:top + out_h, left:left + out_w].contiguous(),
                      prev_homo_cur / prev_homo_cur[:, 2:3, 2:3], cropped)


def object_pixel_share(clip: MovingObjectsClip) -> Tuple[float, float]:
    """Mean and largest share of the frame covered by the objects over the clip."""
    share = clip.object_mask.flatten(1).mean(dim=1)
    return float(share.mean()), float(share.max())
