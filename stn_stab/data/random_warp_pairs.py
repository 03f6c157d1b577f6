"""Random-warp image pairs for training the localisation network (thesis Ch. 4.2, Fig. 4.2).

An image, a random motion, the two views, and the motion: the network learns image alignment from single
images, never from video pairs. Unlike the thesis (which warps the 160x120 image itself and so shows the
network black borders), both views are rendered from a larger source region, so that neither has a border,
as with consecutive video frames.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, List, Optional, Sequence, Tuple

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor
from torch.utils.data import Dataset

from stn_stab.geometry import normalized_corners, normalized_to_pixel
from stn_stab.motion.localization import NET_HEIGHT, NET_WIDTH, _perspective_from_corners

_LUMA = torch.tensor([0.299, 0.587, 0.114])
IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


@dataclass
class JitterRange:
    """Ranges of the random motion between the two views, at the network's 160x120 resolution.

    The defaults cover hand-held jitter between frames a few apart: rotation up to 3 degrees, shifts up to
    8 % of the frame, 5 % zoom and a mild perspective change (each corner moves up to 1.5 % more).
    A fraction ``small_fraction`` of the samples is drawn from ranges ``small_factor`` times smaller so
    that sub-pixel accuracy on small motions is learned too (it is what iterative refinement needs).
    """

    max_angle_deg: float = 3.0
    max_shift_frac: float = 0.08
    max_log_scale: float = 0.05
    max_perspective_frac: float = 0.015
    small_fraction: float = 0.3
    small_factor: float = 0.2

    def __post_init__(self) -> None:
        for name in ("max_angle_deg", "max_shift_frac", "max_log_scale", "max_perspective_frac"):
            if getattr(self, name) < 0:
                raise ValueError(f"JitterRange.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.small_fraction <= 1.0:
            raise ValueError(f"small_fraction must be in [0, 1], got {self.small_fraction}")

    def reach(self) -> float:
        """Upper bound on how far (in normalised units) a corner can move; used for source margins."""
        rot = math.sqrt(2.0) * math.sin(math.radians(self.max_angle_deg))
        return 2 * self.max_shift_frac + rot + math.expm1(self.max_log_scale) * math.sqrt(2.0) \
            + 2 * self.max_perspective_frac


def sample_ref_homo_cur_norm(batch: int, jitter: JitterRange, generator: Optional[torch.Generator] = None,
                             dtype: torch.dtype = torch.float32) -> Tensor:
    """Random motions ``(B, 3, 3)`` ``ref_homo_cur_norm`` in the network's normalised coordinates.

    A similarity about the centre (rotation, zoom, shift) composed with a random perspective jitter of
    the four corners.
    """
    u = torch.rand(batch, 4 + 8, generator=generator, dtype=dtype) * 2 - 1
    factor = torch.where(torch.rand(batch, generator=generator, dtype=dtype) < jitter.small_fraction,
                         torch.full((batch,), jitter.small_factor, dtype=dtype), torch.ones(batch, dtype=dtype))
    u = u * factor[:, None]
    angle = u[:, 0] * math.radians(jitter.max_angle_deg)
    scale = torch.exp(u[:, 1] * jitter.max_log_scale)
    # normalised units span 2 over the frame, so a shift fraction f of the frame is 2 f
    tx = u[:, 2] * 2 * jitter.max_shift_frac
    ty = u[:, 3] * 2 * jitter.max_shift_frac
    corners = normalized_corners(dtype).unsqueeze(0).expand(batch, 4, 2)
    aspect = torch.tensor([1.0, NET_WIDTH / NET_HEIGHT], dtype=dtype)
    # rotate in isotropic (pixel-proportional) units, then back to normalised x / y
    iso = corners * torch.tensor([1.0, 1.0 / aspect[1]], dtype=dtype)
    cos, sin = torch.cos(angle)[:, None], torch.sin(angle)[:, None]
    rot = torch.stack([cos * iso[..., 0] - sin * iso[..., 1], sin * iso[..., 0] + cos * iso[..., 1]], dim=-1)
    moved = rot * scale[:, None, None] * torch.tensor([1.0, aspect[1]], dtype=dtype)
    moved = moved + torch.stack([tx, ty], dim=-1)[:, None, :]
    moved = moved + u[:, 4:].reshape(batch, 4, 2) * 2 * jitter.max_perspective_frac
    # corners of cur (the unit square) land at `moved` in ref
    return _perspective_from_corners(corners, moved)


class ImageFolderSource:
    """Images from any folder tree (e.g. COCO's train2017): ``source[i]`` is ``(3, H, W)`` float in [0, 1]."""

    def __init__(self, root: str, extensions: Sequence[str] = IMAGE_EXTENSIONS) -> None:
        if not os.path.isdir(root):
            raise FileNotFoundError(f"image folder not found: {root}")
        exts = tuple(e.lower() for e in extensions)
        self.paths: List[str] = sorted(str(p) for p in Path(root).rglob("*") if p.suffix.lower() in exts)
        if not self.paths:
            raise ValueError(f"no images with extensions {exts} under {root}")

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, index: int) -> Tensor:
        img = cv2.imread(self.paths[index], cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"cannot read image {self.paths[index]}")
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        return torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).float() / 255.0


class ProceduralSource:
    """A pool of procedural natural-like images (``stn_stab.data.procedural``), made once and cached.

    Training then needs no download at all. The pool is generated lazily, deterministically from ``seed``.
    """

    def __init__(self, num_images: int = 2000, height: int = 192, width: int = 256, seed: int = 0) -> None:
        if num_images < 1:
            raise ValueError(f"num_images must be >= 1, got {num_images}")
        self.num_images = num_images
        self.height = height
        self.width = width
        self.seed = seed
        self._pool: Optional[Tensor] = None

    def __len__(self) -> int:
        return self.num_images

    def _build(self) -> Tensor:
        from stn_stab.data.procedural import random_image

        gen = torch.Generator().manual_seed(self.seed)
        pool = torch.empty(self.num_images, 3, self.height, self.width, dtype=torch.uint8)
        for i in range(self.num_images):
            image = random_image(self.height, self.width, gen, augment_prob=0.0)
            pool[i] = (image * 255).round().clamp(0, 255).to(torch.uint8)
        return pool

    def __getitem__(self, index: int) -> Tensor:
        if self._pool is None:
            self._pool = self._build()
        return self._pool[index].float() / 255.0


# below this downscale a source is resized with antialiasing before the warp (bilinear warps alias)
_ANTIALIAS_BELOW = 0.75


def pair_geometry(height: int, width: int, ref_homo_cur_norm: Tensor, generator: Optional[torch.Generator] = None,
                  min_box_frac: float = 0.75, margin: float = 0.0) -> Tuple[float, Tensor]:
    """Choose a random 4:3 box in a ``height x width`` source and the warps that render the two views.

    Returns:
        ``resize``: factor by which to resize the source first (1.0 = none), and ``view_homo_src``
        ``(2, 3, 3)``: pixel homographies from the (resized) source to the ``ref`` and ``cur`` views, with
        ``cur(x) = ref(ref_homo_cur(x))``.
    """
    grow = 1.0 + margin
    max_w = min(width / grow, height * NET_WIDTH / NET_HEIGHT / grow)
    r = torch.rand(3, generator=generator).tolist()
    box_w = max_w * (min_box_frac + (1 - min_box_frac) * r[0])
    resize = 1.0
    if NET_WIDTH / box_w < _ANTIALIAS_BELOW:
        resize = NET_WIDTH / box_w
        height, width = max(int(round(height * resize)), 1), max(int(round(width * resize)), 1)
        box_w = box_w * resize
    box_h = box_w * NET_HEIGHT / NET_WIDTH
    pad_x = (grow - 1) * box_w / 2
    pad_y = (grow - 1) * box_h / 2
    left = pad_x + r[1] * max(width - box_w - 2 * pad_x, 0.0)
    top = pad_y + r[2] * max(height - box_h - 2 * pad_y, 0.0)
    # ref_pix = ref_homo_src @ src_pix: the box scaled onto the 160x120 grid
    sx, sy = (NET_WIDTH - 1) / max(box_w - 1, 1.0), (NET_HEIGHT - 1) / max(box_h - 1, 1.0)
    ref_homo_src = torch.tensor([[sx, 0.0, -sx * left], [0.0, sy, -sy * top], [0.0, 0.0, 1.0]])
    ref_homo_cur = normalized_to_pixel(ref_homo_cur_norm[None].float(), NET_HEIGHT, NET_WIDTH)[0]
    cur_homo_src = torch.linalg.inv(ref_homo_cur) @ ref_homo_src
    return resize, torch.stack([ref_homo_src, cur_homo_src])


def _resize(image: Tensor, resize: float) -> Tensor:
    if resize == 1.0:
        return image
    size = (max(int(round(image.shape[-2] * resize)), 1), max(int(round(image.shape[-1] * resize)), 1))
    return F.interpolate(image[None], size=size, mode="bilinear", antialias=True, align_corners=False)[0]


def _render(images: Tensor, view_homo_src: Tensor) -> Tensor:
    """``(B, C, h, w)`` sources and ``(B, 2, 3, 3)`` warps -> views ``(B, 2, C, 120, 160)``.

    One ``grid_sample`` per batch with both views stacked in the grid, which avoids copying each source
    once per view (what ``kornia.geometry.warp_perspective`` on an expanded batch would do).
    """
    batch, channels, height, width = images.shape
    ys, xs = torch.meshgrid(torch.arange(NET_HEIGHT, dtype=images.dtype),
                            torch.arange(NET_WIDTH, dtype=images.dtype), indexing="ij")
    pix = torch.stack([xs, ys, torch.ones_like(xs)], dim=-1).reshape(-1, 3)        # (N, 3)
    src_homo_view = torch.linalg.inv(view_homo_src.to(images.dtype))                # (B, 2, 3, 3)
    src = pix @ src_homo_view.transpose(-1, -2)                                     # (B, 2, N, 3)
    src = src[..., :2] / src[..., 2:3]
    scale = torch.tensor([2.0 / max(width - 1, 1), 2.0 / max(height - 1, 1)], dtype=images.dtype)
    grid = (src * scale - 1.0).reshape(batch, 2 * NET_HEIGHT, NET_WIDTH, 2)
    views = F.grid_sample(images, grid, mode="bilinear", padding_mode="border", align_corners=True)
    return views.reshape(batch, channels, 2, NET_HEIGHT, NET_WIDTH).transpose(1, 2)


def render_pair(image: Tensor, ref_homo_cur_norm: Tensor, generator: Optional[torch.Generator] = None,
                min_box_frac: float = 0.75, margin: float = 0.0) -> Tuple[Tensor, Tensor]:
    """Render a reference view and its warped view of ``image`` at 160x120, without black borders.

    Args:
        image: ``(3, H, W)`` source image in [0, 1].
        ref_homo_cur_norm: ``(3, 3)`` motion in the network's normalised coordinates.
        generator: randomness for the box's size and position.
        min_box_frac: smallest box, as a fraction of the largest 4:3 box that fits with the margin.
        margin: normalised reach of the motion (see :meth:`JitterRange.reach`).

    Returns:
        ``ref`` and ``cur``, each ``(3, 120, 160)``, with ``cur(x) = ref(ref_homo_cur(x))``.
    """
    resize, view_homo_src = pair_geometry(image.shape[-2], image.shape[-1], ref_homo_cur_norm, generator,
                                          min_box_frac, margin)
    views = _render(_resize(image, resize)[None], view_homo_src[None])[0]
    return views[0], views[1]


PhotometricFn = Callable[[Tensor, torch.Generator], Tensor]


class RandomWarpPairs(Dataset):
    """Dataset of ``(ref, cur, ref_homo_cur_norm)`` training pairs (thesis Fig. 4.2).

    Item ``i`` is deterministic given ``seed`` and ``i`` (so validation sets are fixed), and reproduces
    its warp exactly: ``cur = warp(ref)`` by the returned motion, wherever both are inside the source.

    Args:
        source: indexable image source (:class:`ImageFolderSource`, :class:`ProceduralSource`, or any
            sequence of ``(3, H, W)`` tensors).
        length: samples per epoch (images are reused with new boxes and motions).
        jitter: the motion distribution.
        photometric: optional ``fn(pairs (B, 2, 3, H, W), generator) -> pairs`` applying the same change
            to both views of a pair (dark, low contrast, blur, noise...), e.g.
            ``stn_stab.data.procedural.photometric_augment``. Its randomness is drawn once per fetched batch.
        augment_fraction: fraction of pairs that get ``photometric`` (the rest stay clean; it also halves
            the augmentation's cost, which dominates data loading on a CPU).
        grey: render grey views ``(1, 120, 160)`` (what the network uses: 3x cheaper) instead of RGB.
        seed: base seed.
    """

    def __init__(self, source: Sequence[Tensor], length: int = 10000, jitter: Optional[JitterRange] = None,
                 photometric: Optional[PhotometricFn] = None, augment_fraction: float = 0.5, grey: bool = False,
                 seed: int = 0) -> None:
        if length < 1:
            raise ValueError(f"length must be >= 1, got {length}")
        self.source = source
        self.length = length
        self.jitter = jitter if jitter is not None else JitterRange()
        self.photometric = photometric
        self.grey = grey
        if not 0.0 <= augment_fraction <= 1.0:
            raise ValueError(f"augment_fraction must be in [0, 1], got {augment_fraction}")
        self.augment_fraction = augment_fraction
        self.seed = seed
        self.epoch = 0

    def __len__(self) -> int:
        return self.length

    def set_epoch(self, epoch: int) -> None:
        """New random boxes and motions each epoch (called by the data module)."""
        self.epoch = epoch

    def _sample(self, index: int) -> Tuple[torch.Generator, Tensor, Tensor, float, Tensor, bool]:
        gen = torch.Generator().manual_seed(hash((self.seed, self.epoch, index)) & 0x7FFFFFFF)
        image = self.source[int(torch.randint(len(self.source), (1,), generator=gen))]
        if bool(torch.rand(1, generator=gen) < 0.5):
            image = image.flip(-1)
        if self.grey:
            image = (image * _LUMA.to(image.dtype).view(3, 1, 1)).sum(dim=0, keepdim=True)
        ref_homo_cur_norm = sample_ref_homo_cur_norm(1, self.jitter, gen)[0]
        resize, view_homo_src = pair_geometry(image.shape[-2], image.shape[-1], ref_homo_cur_norm, gen,
                                              margin=self.jitter.reach())
        augment = bool(torch.rand(1, generator=gen) < self.augment_fraction)
        return gen, _resize(image, resize), ref_homo_cur_norm, resize, view_homo_src, augment

    def __getitem__(self, index: int) -> Tuple[Tensor, Tensor, Tensor]:
        return self.__getitems__([index])[0]

    def __getitems__(self, indices: List[int]) -> List[Tuple[Tensor, Tensor, Tensor]]:
        """Batched fetch (used by ``DataLoader``): sources of equal size are warped in one call."""
        samples = [self._sample(i) for i in indices]
        out: List[Optional[Tuple[Tensor, Tensor, Tensor]]] = [None] * len(samples)
        groups: dict = {}
        for k, sample in enumerate(samples):
            groups.setdefault(tuple(sample[1].shape), []).append(k)
        for members in groups.values():
            images = torch.stack([samples[k][1] for k in members])
            views = _render(images, torch.stack([samples[k][4] for k in members]))
            chosen = [j for j, k in enumerate(members) if samples[k][5]]
            if self.photometric is not None and chosen:
                sub = views[chosen]
                channels = sub.shape[2]
                rgb = sub.expand(-1, -1, 3, -1, -1) if channels == 1 else sub
                rgb = self.photometric(rgb, samples[members[chosen[0]]][0])
                views[chosen] = rgb.mean(dim=2, keepdim=True) if channels == 1 else rgb
            for j, k in enumerate(members):
                out[k] = (views[j, 0], views[j, 1], samples[k][2])
        return out  # type: ignore[return-value]
