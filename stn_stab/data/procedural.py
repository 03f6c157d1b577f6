r"""Procedural, natural-image-like images and stable camera clips, made on the fly with no downloads.

They let the motion network be trained offline on a fresh machine and give demos and tests their clips:

* :func:`fractal_noise` - Gaussian random fields with a :math:`1/f^{\beta}` power spectrum ("clouds").
* :func:`dead_leaves` - the dead-leaves model: occluding discs, ellipses, rectangles and lines with a
  :math:`r^{-3}` size law, each filled with its own colour and 1/f texture. Its power spectrum falls off
  roughly as :math:`1/f^2`, like that of natural images.
* :func:`random_image` - a mixture of dead leaves, clouds and textured gradients, then
  :func:`photometric_augment` (dark, low contrast, blur, sensor noise, low texture, colour changes).
* :func:`render_scene_video` - a stable "camera" clip: a window moving slowly (pan plus gentle zoom) over a
  large procedural canvas, with optional small objects moving on their own.

Every image is ``(3, H, W)`` (or batched ``(..., 3, H, W)``) RGB in ``[0, 1]``, made on the generator's
device, and fully determined by the state of the ``torch.Generator`` passed in.
"""

import math
from typing import Iterator, List, NamedTuple, Optional, Tuple

import torch
from kornia.filters import gaussian_blur2d
from kornia.geometry.transform import warp_perspective
from torch import Tensor, nn

__all__ = [
    "fractal_noise",
    "dead_leaves",
    "clouds",
    "textured_gradient",
    "random_image",
    "photometric_augment",
    "render_scene_video",
    "render_scene_video_stream",
    "SceneStream",
    "DeadLeaves",
    "RandomImage",
    "PhotometricAugment",
    "SceneVideo",
]

@torch.jit.ignore
def _generator_device(generator: torch.Generator) -> torch.device:
    # TorchScript cannot read Generator.device; random numbers must be made on the generator's device.
    if not isinstance(generator, torch.Generator):
        raise TypeError(f"generator must be a torch.Generator, got {type(generator).__name__}")
    return generator.device


@torch.jit.ignore
def _gaussian_blur(images: Tensor, sigmas: Tensor) -> Tensor:
    """Blur each image ``(N, C, H, W)`` with its own sigma ``(N,)`` (pixels), reflecting at the borders."""
    # kornia.filters.gaussian_blur2d does not compile under TorchScript (ignored here so that the modules do).
    # A sigma tensor makes kornia run one grouped convolution, several times slower on CPU than one plain
    # single-channel convolution per image.
    out = []
    for image, sigma in zip(images, sigmas.tolist(), strict=True):
        size = 2 * int(math.ceil(3.0 * sigma)) + 1
        flat = image[:, None]
        out.append(gaussian_blur2d(flat, (size, size), (sigma, sigma), border_type="reflect")[:, 0])
    return torch.stack(out, 0)


def _binomial_blur(image: Tensor) -> Tensor:
    """The 3x3 binomial filter ``[1, 2, 1]^T [1, 2, 1] / 16`` (a Gaussian of sigma ~0.7 px) on ``(C, H, W)``.

    Written with slices because on CPU that is much faster than a convolution or pooling call on one image.
    """
    padded = torch.nn.functional.pad(image[None], [1, 1, 1, 1], mode="replicate")[0]
    rows = padded[..., :-2, :] + 2.0 * padded[..., 1:-1, :] + padded[..., 2:, :]
    return (rows[..., :-2] + 2.0 * rows[..., 1:-1] + rows[..., 2:]) / 16.0


def _uniform(shape: List[int], low: float, high: float, generator: torch.Generator, device: torch.device,
             dtype: torch.dtype) -> Tensor:
    return low + (high - low) * torch.rand(shape, generator=generator, device=device, dtype=dtype)


def _check_size(height: int, width: int) -> None:
    if height < 2 or width < 2:
        raise ValueError(f"height and width must be >= 2, got {height}x{width}")


def _check_probability(p: float, name: str) -> None:
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {p}")


def fractal_noise(height: int, width: int, generator: torch.Generator, batch_size: int = 1,
                  spectral_exponent: float = 2.0, dtype: torch.dtype = torch.float32) -> Tensor:
    r"""Gaussian random fields whose power spectrum falls off as :math:`1/f^{\beta}` ("clouds").

    White Gaussian noise is shaped in the Fourier domain, which is the same as summing band-pass noise octaves
    with amplitudes following the power law, without the octave-boundary artefacts. ``spectral_exponent=2`` is
    the spectrum of natural images; larger values give smoother fields.

    Args:
        height: image height in pixels.
        width: image width in pixels.
        generator: the source of randomness; the fields are made on its device.
        batch_size: number ``B`` of independent fields.
        spectral_exponent: :math:`\beta`, the power-spectrum slope (power :math:`\propto f^{-\beta}`).
        dtype: floating-point dtype of the result.

    Returns:
        ``(B, H, W)`` fields, each with zero mean and unit standard deviation.
    """
    _check_size(height, width)
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    device = _generator_device(generator)
    fy = torch.fft.fftfreq(height, device=device, dtype=dtype)
    fx = torch.fft.rfftfreq(width, device=device, dtype=dtype)
    freq = torch.sqrt(fy[:, None] ** 2 + fx[None, :] ** 2)
    # the lowest frequency the image can hold; below it (the DC term) the power law would blow up
    lowest = 1.0 / float(max(height, width))
    amplitude = freq.clamp_min(lowest) ** (-0.5 * spectral_exponent)
    amplitude[0, 0] = 0.0
    white = torch.randn([batch_size, height, width], generator=generator, device=device, dtype=dtype)
    # no DC term, so the field has zero mean and its norm gives the standard deviation
    field = torch.fft.irfft2(torch.fft.rfft2(white) * amplitude, s=[height, width])
    std = torch.linalg.vector_norm(field, dim=(-2, -1), keepdim=True) / math.sqrt(height * width)
    return field / std.clamp_min(1e-12)


def _random_colours(n: int, generator: torch.Generator, device: torch.device, dtype: torch.dtype) -> Tensor:
    # a grey level mixed with a random RGB colour: natural colours are mostly desaturated
    grey = _uniform([n, 1], 0.05, 0.95, generator, device, dtype)
    rgb = torch.rand([n, 3], generator=generator, device=device, dtype=dtype)
    saturation = _uniform([n, 1], 0.0, 0.8, generator, device, dtype)
    return grey + saturation * (rgb - grey)


def _shape_labels(height: int, width: int, cx: Tensor, cy: Tensor, half_x: Tensor, half_y: Tensor,
                  angle: Tensor, is_rect: Tensor) -> Tensor:
    """Rasterise occluding shapes: the label of the front-most shape over each pixel centre.

    Shape ``i`` (label ``i + 1``; later shapes are in front) is an ellipse, or a rectangle where ``is_rect``,
    centred at ``(cx, cy)`` pixels, with half-axes ``half_x`` and ``half_y`` rotated by ``angle`` (radians,
    x towards y). All inputs are ``(N,)``.

    Each shape is tested only on the 8x8 tiles its bounding box touches, and the front-most shape of every
    pixel is found with one ``scatter_reduce``: the work follows the shapes' area, not ``N * H * W``.

    Returns:
        ``(H, W)`` int64 labels, 0 where no shape covers the pixel.
    """
    device, dtype = cx.device, cx.dtype
    n = cx.shape[0]
    cos, sin = torch.cos(angle), torch.sin(angle)
    # bounding boxes (of the rotated rectangle, which also holds the ellipse) in tile units
    tile = 8
    tiles_y = (height + tile - 1) // tile
    tiles_x = (width + tile - 1) // tile
    extent_x = (half_x * cos).abs() + (half_y * sin).abs()
    extent_y = (half_x * sin).abs() + (half_y * cos).abs()
    visible = (cx + extent_x >= 0) & (cx - extent_x <= width - 1) & (cy + extent_y >= 0) & (
        cy - extent_y <= height - 1)
    tx0 = torch.floor((cx - extent_x) / tile).clamp(0, tiles_x - 1).long()
    tx1 = torch.floor((cx + extent_x) / tile).clamp(0, tiles_x - 1).long()
    ty0 = torch.floor((cy - extent_y) / tile).clamp(0, tiles_y - 1).long()
    ty1 = torch.floor((cy + extent_y) / tile).clamp(0, tiles_y - 1).long()
    span_x = tx1 - tx0 + 1
    counts = span_x * (ty1 - ty0 + 1) * visible.long()
    # one (shape, tile) pair per tile that each shape's box touches
    shape_of_pair = torch.repeat_interleave(torch.arange(n, device=device), counts)
    first_pair = torch.cumsum(counts, 0) - counts
    ints = torch.stack([tx0, ty0, span_x, first_pair], 1)[shape_of_pair]
    local = torch.arange(shape_of_pair.shape[0], device=device) - ints[:, 3]
    pair_tx = ints[:, 0] + local % ints[:, 2]
    pair_ty = ints[:, 1] + torch.div(local, ints[:, 2], rounding_mode="floor")
    # pixel tests in each shape's own frame: (P, tile, tile) by broadcasting (P, 1, tile) with (P, tile, 1)
    floats = torch.stack([cx, cy, cos / half_x, sin / half_x, cos / half_y, sin / half_y], 1)[shape_of_pair]
    offsets = torch.arange(tile, device=device)
    xs = pair_tx[:, None] * tile + offsets[None, :]
    ys = pair_ty[:, None] * tile + offsets[None, :]
    dx = (xs.to(dtype) - floats[:, 0:1])[:, None, :]
    dy = (ys.to(dtype) - floats[:, 1:2])[:, :, None]
    along = dx * floats[:, 2, None, None] + dy * floats[:, 3, None, None]
    across = dy * floats[:, 4, None, None] - dx * floats[:, 5, None, None]
    # the ellipse lies inside its rectangle, so a rectangle pixel is an ellipse pixel or a corner pixel
    inside = along * along + across * across <= 1.0
    in_box = (along.abs() <= 1.0) & (across.abs() <= 1.0)
    inside = inside | (in_box & is_rect[shape_of_pair][:, None, None])
    # label 0 is the background; shape i is label i + 1 and later shapes (higher labels) are in front
    labels_of_pair = inside.long() * (shape_of_pair + 1)[:, None, None]
    padded_width = tiles_x * tile
    flat_index = (ys[:, :, None] * padded_width + xs[:, None, :]).reshape(-1)
    labels = torch.zeros([tiles_y * tile * padded_width], dtype=torch.long, device=device)
    labels = labels.scatter_reduce(0, flat_index, labels_of_pair.reshape(-1), reduce="amax")
    return labels.view(tiles_y * tile, padded_width)[:height, :width]


def dead_leaves(height: int, width: int, generator: torch.Generator, n_shapes: Optional[int] = None,
                min_radius_frac: float = 0.02, max_radius_frac: float = 0.5, rect_prob: float = 0.3,
                line_prob: float = 0.05, texture_strength: float = 0.15, antialias: bool = True,
                dtype: torch.dtype = torch.float32) -> Tensor:
    r"""A dead-leaves image: random occluding shapes with a scale-invariant size law, colour and texture.

    Shapes fall one on top of the other (the last drawn is in front). Their size ("radius", the radius of the
    disc of the same area) follows :math:`p(r) \propto r^{-3}` between ``min_radius_frac`` and
    ``max_radius_frac`` times ``min(H, W)``, so every octave of scale covers the same area, as in natural
    images. Shapes are ellipses (discs when round), rotated rectangles (so that corners exist) and thin lines.
    Each shape (and the background) is a random colour plus one of a few 1/f texture fields at a random
    strength, so that surfaces are not flat.

    Shapes are rasterised on 8x8 tiles: each shape is only tested on the tiles its bounding box touches, and
    the front-most shape of every pixel is found with one ``scatter_reduce``: much faster than testing each shape
    on the whole image.

    Args:
        height: image height ``H`` in pixels.
        width: image width ``W`` in pixels.
        generator: the source of randomness; the image is made on its device.
        n_shapes: number of shapes; ``None`` picks 600 for a square-ish image, more for elongated ones
            (the size law is relative to ``min(H, W)``, so this keeps the coverage the same).
        min_radius_frac: smallest shape radius, as a fraction of ``min(H, W)``.
        max_radius_frac: largest shape radius, as a fraction of ``min(H, W)``.
        rect_prob: probability of a shape being a rectangle.
        line_prob: probability of a shape being a line (a thin, long rectangle); the rest are ellipses.
        texture_strength: largest standard deviation of the texture added to a shape's colour.
        antialias: soften the edges with a 3x3 binomial filter (sigma ~0.7 px), as a lens would.
        dtype: floating-point dtype of the result.

    Returns:
        ``(3, H, W)`` RGB image in ``[0, 1]``.
    """
    _check_size(height, width)
    if not 0.0 < min_radius_frac <= max_radius_frac:
        raise ValueError(
            f"need 0 < min_radius_frac <= max_radius_frac, got {min_radius_frac} and {max_radius_frac}")
    _check_probability(rect_prob, "rect_prob")
    _check_probability(line_prob, "line_prob")
    _check_probability(rect_prob + line_prob, "rect_prob + line_prob")
    if texture_strength < 0.0:
        raise ValueError(f"texture_strength must be >= 0, got {texture_strength}")
    device = _generator_device(generator)
    short = float(min(height, width))
    if n_shapes is None:
        n = int(round(600.0 * height * width / (short * short) * 0.75))
    else:
        n = n_shapes
    if n < 1:
        raise ValueError(f"n_shapes must be >= 1, got {n}")

    # sizes by inverting the CDF of p(r) ~ r^-3 on [rmin, rmax]
    rmin, rmax = min_radius_frac * short, max_radius_frac * short
    u = torch.rand([n], generator=generator, device=device, dtype=dtype)
    radius = (rmin ** -2 - u * (rmin ** -2 - rmax ** -2)) ** -0.5
    kind = torch.rand([n], generator=generator, device=device, dtype=dtype)
    is_line = kind < line_prob
    is_rect = (kind < line_prob + rect_prob) | is_line
    aspect = torch.exp(_uniform([n], -math.log(2.5), math.log(2.5), generator, device, dtype))
    half_x = radius * torch.sqrt(aspect)
    half_y = radius / torch.sqrt(aspect)
    # lines: the radius is half the length, the thickness is a few pixels
    thickness = _uniform([n], 0.6, 2.0, generator, device, dtype) + 0.03 * radius
    half_x = torch.where(is_line, radius * 1.5, half_x)
    half_y = torch.where(is_line, thickness, half_y)
    angle = _uniform([n], 0.0, math.pi, generator, device, dtype)
    # a quarter of the rectangles are axis-aligned, like much of the man-made world
    axis_aligned = is_rect & (torch.rand([n], generator=generator, device=device, dtype=dtype) < 0.25)
    angle = torch.where(axis_aligned, torch.zeros_like(angle), angle)
    cx = _uniform([n], -0.05 * width, 1.05 * width, generator, device, dtype)
    cy = _uniform([n], -0.05 * height, 1.05 * height, generator, device, dtype)
    labels = _shape_labels(height, width, cx, cy, half_x, half_y, angle, is_rect).reshape(-1)

    colours = _random_colours(n + 1, generator, device, dtype)
    n_textures = 3
    textures = fractal_noise(height, width, generator, n_textures, 2.0, dtype).view(n_textures, -1)
    texture_id = torch.randint(0, n_textures, [n + 1], generator=generator, device=device)
    texture_amp = texture_strength * torch.rand([n + 1], generator=generator, device=device, dtype=dtype)
    texture = textures.gather(0, texture_id[labels][None, :])[0] * texture_amp[labels]
    image = (colours[labels] + texture[:, None]).t().reshape(3, height, width)
    if antialias:
        image = _binomial_blur(image)
    return image.clamp(0.0, 1.0)


def clouds(height: int, width: int, generator: torch.Generator, dtype: torch.dtype = torch.float32) -> Tensor:
    """A colour 1/f-noise image ("clouds"): a luminance field plus weaker, smoother chroma fields.

    Returns:
        ``(3, H, W)`` RGB image in ``[0, 1]``.
    """
    _check_size(height, width)
    device = _generator_device(generator)
    exponent = float(_uniform([1], 2.2, 3.2, generator, device, torch.float64).item())
    luminance = fractal_noise(height, width, generator, 1, exponent, dtype)
    chroma = fractal_noise(height, width, generator, 3, exponent + 0.5, dtype)
    contrast = _uniform([1, 1, 1], 0.1, 0.25, generator, device, dtype)
    chroma_amp = _uniform([1, 1, 1], 0.0, 0.5, generator, device, dtype)
    base = _random_colours(1, generator, device, dtype).view(3, 1, 1)
    image = base + contrast * (luminance + chroma_amp * chroma)
    return image.clamp(0.0, 1.0)


def textured_gradient(height: int, width: int, generator: torch.Generator,
                      dtype: torch.dtype = torch.float32) -> Tensor:
    """A smooth linear colour gradient in a random direction with 1/f texture on top (walls, sky, floors).

    Returns:
        ``(3, H, W)`` RGB image in ``[0, 1]``.
    """
    _check_size(height, width)
    device = _generator_device(generator)
    ends = _random_colours(2, generator, device, dtype)
    angle = _uniform([1], 0.0, 2.0 * math.pi, generator, device, dtype)
    ys = torch.linspace(-0.5, 0.5, height, device=device, dtype=dtype)[:, None]
    xs = torch.linspace(-0.5, 0.5, width, device=device, dtype=dtype)[None, :]
    ramp = (xs * torch.cos(angle) + ys * torch.sin(angle)).clamp(-0.5, 0.5) + 0.5  # (H, W) in [0, 1]
    image = ends[0].view(3, 1, 1) + (ends[1] - ends[0]).view(3, 1, 1) * ramp
    texture = fractal_noise(height, width, generator, 1, float(_uniform([1], 1.5, 2.5, generator, device,
                                                                          torch.float64).item()), dtype)
    strength = _uniform([1, 1, 1], 0.03, 0.12, generator, device, dtype)
    return (image + strength * texture).clamp(0.0, 1.0)


def random_image(height: int, width: int, generator: torch.Generator, dead_leaves_weight: float = 0.6,
                 clouds_weight: float = 0.2, gradient_weight: float = 0.2, augment_prob: float = 0.15,
                 dtype: torch.dtype = torch.float32) -> Tensor:
    """A procedural training image: dead leaves, clouds or a textured gradient, then photometric changes.

    Args:
        height: image height ``H`` in pixels.
        width: image width ``W`` in pixels.
        generator: the source of randomness; the image is made on its device.
        dead_leaves_weight: relative frequency of :func:`dead_leaves` images.
        clouds_weight: relative frequency of :func:`clouds` images.
        gradient_weight: relative frequency of :func:`textured_gradient` images.
        augment_prob: probability of each effect of :func:`photometric_augment` (0 disables them).
        dtype: floating-point dtype of the result.

    Returns:
        ``(3, H, W)`` RGB image in ``[0, 1]``.
    """
    _check_size(height, width)
    _check_probability(augment_prob, "augment_prob")
    weights = [dead_leaves_weight, clouds_weight, gradient_weight]
    if min(weights) < 0.0 or sum(weights) <= 0.0:
        raise ValueError(f"the image-kind weights must be >= 0 and not all 0, got {weights}")
    device = _generator_device(generator)
    probs = torch.tensor(weights, dtype=torch.float64, device=device)
    choice = int(torch.multinomial(probs, 1, generator=generator).item())
    if choice == 0:
        image = dead_leaves(height, width, generator, dtype=dtype)
    elif choice == 1:
        image = clouds(height, width, generator, dtype)
    else:
        image = textured_gradient(height, width, generator, dtype)
    if augment_prob > 0.0:
        image = photometric_augment(image, generator, augment_prob, augment_prob, augment_prob,
                                    augment_prob, augment_prob, augment_prob)
    return image


def _hue_rotation(angle: Tensor) -> Tensor:
    # rotation of RGB space about the grey axis (1, 1, 1) / sqrt(3): a hue shift that keeps grey grey
    cos, sin = torch.cos(angle), torch.sin(angle)
    third = 1.0 / 3.0
    root = math.sqrt(third)
    a = cos + third * (1.0 - cos)
    b = third * (1.0 - cos) - root * sin
    c = third * (1.0 - cos) + root * sin
    rows = [torch.stack([a, b, c], -1), torch.stack([c, a, b], -1), torch.stack([b, c, a], -1)]
    return torch.stack(rows, -2)  # (..., 3, 3)


def photometric_augment(images: Tensor, generator: torch.Generator, p_color: float = 0.2,
                        p_low_contrast: float = 0.2, p_dark: float = 0.2, p_low_texture: float = 0.1,
                        p_blur: float = 0.2, p_noise: float = 0.2) -> Tensor:
    """Random photometric changes that mimic hard capture conditions, shared within groups of images.

    Each effect is applied to each group independently with its probability, in this order:

    * colour: white-balance gains in ``[0.85, 1.15]``, saturation in ``[0.5, 1.5]``, hue shift up to 20 deg;
    * low texture: flat regions - the image is replaced by a strongly blurred copy (sigma 4-8 px) under a
      smooth random mask;
    * low contrast: compression towards the group mean by a factor in ``[0.2, 0.5]``;
    * dark: gamma in ``[2, 4]``, then a gain in ``[0.1, 0.5]``, plus Gaussian noise (sigma 0.005-0.02);
    * blur: Gaussian blur, sigma in ``[0.5, 2.5]`` px (``kornia.filters.gaussian_blur2d``);
    * sensor noise: Gaussian, sigma in ``[0.005, 0.05]``.

    Every image of a group gets the same change except the noise, which is drawn per image: a training pair
    ``(2, 3, H, W)`` passed as a group ``(1, 2, 3, H, W)`` stays photometrically consistent.

    Args:
        images: ``(3, H, W)`` one image, ``(B, 3, H, W)`` B independent images, or ``(B, G, 3, H, W)``
            B groups of G images that share their change. RGB in ``[0, 1]``.
        generator: the source of randomness, on the images' device.
        p_color: probability of the colour change.
        p_low_contrast: probability of the low-contrast change.
        p_dark: probability of the dark (underexposed) change.
        p_low_texture: probability of the flat-region change.
        p_blur: probability of the blur.
        p_noise: probability of the sensor noise.

    Returns:
        Images of the same shape, in ``[0, 1]``. Differentiable with respect to ``images``.
    """
    if not isinstance(images, Tensor):
        raise TypeError(f"images must be a torch.Tensor, got {type(images).__name__}")
    if not images.is_floating_point():
        raise TypeError(f"images must be a floating-point tensor, got {images.dtype}")
    if images.dim() < 3 or images.dim() > 5 or images.shape[-3] != 3:
        raise ValueError(f"images must be (3, H, W), (B, 3, H, W) or (B, G, 3, H, W), got {images.shape}")
    probs = [p_color, p_low_contrast, p_dark, p_low_texture, p_blur, p_noise]
    for p in probs:
        _check_probability(p, "every effect probability")
    shape = images.shape
    height, width = shape[-2], shape[-1]
    if images.dim() == 3:
        groups = 1
        group_size = 1
    elif images.dim() == 4:
        groups = shape[0]
        group_size = 1
    else:
        groups = shape[0]
        group_size = shape[1]
    x = images.reshape(groups, group_size, 3, height, width)
    device, dtype = images.device, images.dtype
    apply = torch.rand([groups, 6], generator=generator, device=device, dtype=dtype) < torch.tensor(
        probs, device=device, dtype=dtype)

    group_shape = [groups, 1, 1, 1, 1]
    if bool(apply[:, 0].any()):
        gains = _uniform([groups, 1, 3, 1, 1], 0.85, 1.15, generator, device, dtype)
        saturation = _uniform(group_shape, 0.5, 1.5, generator, device, dtype)
        hue = _uniform([groups], -math.pi / 9.0, math.pi / 9.0, generator, device, dtype)
        mix = _hue_rotation(hue)  # (groups, 3, 3)
        changed = torch.einsum("bij,bgjhw->bgihw", mix, x) * gains
        # BT.601 luma weights: the grey of an RGB colour
        luma = torch.tensor([0.299, 0.587, 0.114], device=device, dtype=dtype).view(1, 1, 3, 1, 1)
        grey = (changed * luma).sum(dim=2, keepdim=True)
        changed = (grey + saturation * (changed - grey)).clamp(0.0, 1.0)
        x = torch.where(apply[:, 0].view(group_shape), changed, x)
    if bool(apply[:, 3].any()):
        idx = apply[:, 3].nonzero()[:, 0]
        sub = x[idx]
        n_sub = sub.shape[0]
        sigma = _uniform([n_sub], 4.0, 8.0, generator, device, torch.float64).repeat_interleave(group_size)
        flat = _gaussian_blur(sub.reshape(n_sub * group_size, 3, height, width), sigma)
        field = fractal_noise(height, width, generator, n_sub, 3.5, dtype).view(n_sub, 1, 1, height, width)
        threshold = _uniform([n_sub, 1, 1, 1, 1], -0.8, 0.4, generator, device, dtype)
        mask = torch.sigmoid(4.0 * (field - threshold))
        sub = sub + mask * (flat.view(sub.shape) - sub)
        x = x.index_copy(0, idx, sub)
    if bool(apply[:, 1].any()):
        factor = _uniform(group_shape, 0.2, 0.5, generator, device, dtype)
        mean = x.mean(dim=(1, 2, 3, 4), keepdim=True)
        x = torch.where(apply[:, 1].view(group_shape), mean + factor * (x - mean), x)
    if bool(apply[:, 2].any()):
        gamma = _uniform(group_shape, 2.0, 4.0, generator, device, dtype)
        gain = _uniform(group_shape, 0.1, 0.5, generator, device, dtype)
        sigma = _uniform(group_shape, 0.005, 0.02, generator, device, dtype)
        noise = torch.randn(x.shape, generator=generator, device=device, dtype=dtype)
        # clamp keeps pow's gradient finite at 0
        dark = gain * x.clamp(1e-6, 1.0) ** gamma + sigma * noise
        x = torch.where(apply[:, 2].view(group_shape), dark, x)
    if bool(apply[:, 4].any()):
        idx = apply[:, 4].nonzero()[:, 0]
        sub = x[idx]
        n_sub = sub.shape[0]
        sigma = _uniform([n_sub], 0.5, 2.5, generator, device, torch.float64).repeat_interleave(group_size)
        blurred = _gaussian_blur(sub.reshape(n_sub * group_size, 3, height, width), sigma)
        x = x.index_copy(0, idx, blurred.view(sub.shape))
    if bool(apply[:, 5].any()):
        sigma = _uniform(group_shape, 0.005, 0.05, generator, device, dtype)
        noise = torch.randn(x.shape, generator=generator, device=device, dtype=dtype)
        x = torch.where(apply[:, 5].view(group_shape), x + sigma * noise, x)
    return x.clamp(0.0, 1.0).reshape(shape)


def _translation(tx: Tensor, ty: Tensor) -> Tensor:
    out = torch.eye(3, dtype=tx.dtype, device=tx.device).repeat(tx.shape[0], 1, 1)
    out[:, 0, 2] = tx
    out[:, 1, 2] = ty
    return out


def _rotation_scale(angle: Tensor, scale: Tensor) -> Tensor:
    out = torch.eye(3, dtype=angle.dtype, device=angle.device).repeat(angle.shape[0], 1, 1)
    out[:, 0, 0] = scale * torch.cos(angle)
    out[:, 0, 1] = -scale * torch.sin(angle)
    out[:, 1, 0] = scale * torch.sin(angle)
    out[:, 1, 1] = scale * torch.cos(angle)
    return out


def _scene_setup(num_frames: int, height: int, width: int, generator: torch.Generator,
                 pan_px_per_frame: Tuple[float, float], zoom_amplitude: float, zoom_period_frames: float,
                 num_objects: Optional[int], canvas_scale: float,
                 dtype: torch.dtype) -> Tuple[Tensor, Tensor, List[Tensor], List[Tensor]]:
    """Every random draw of :func:`render_scene_video`: canvas, camera ``frame_homo_canvas`` ``(T, 3, 3)``,
    premultiplied RGBA sprites and their ``canvas_homo_sprite`` paths ``(T, 3, 3)``."""
    _check_size(height, width)
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    if canvas_scale < 1.0:
        raise ValueError(f"canvas_scale must be >= 1, got {canvas_scale}")
    if zoom_period_frames <= 0.0:
        raise ValueError(f"zoom_period_frames must be > 0, got {zoom_period_frames}")
    device = _generator_device(generator)
    t = torch.arange(num_frames, device=device, dtype=dtype)
    phase = float(_uniform([1], 0.0, 2.0 * math.pi, generator, device, torch.float64).item())
    zoom = torch.exp(zoom_amplitude * torch.sin(2.0 * math.pi * t / zoom_period_frames + phase))
    pan_x, pan_y = t * pan_px_per_frame[0], t * pan_px_per_frame[1]
    frame_cx, frame_cy = (width - 1) / 2.0, (height - 1) / 2.0
    # the window's extent about its centre, over the whole path, fixes the canvas size
    half_w, half_h = zoom * (frame_cx + 1.0), zoom * (frame_cy + 1.0)
    min_x, max_x = float((pan_x - half_w).min().item()), float((pan_x + half_w).max().item())
    min_y, max_y = float((pan_y - half_h).min().item()), float((pan_y + half_h).max().item())
    margin = 4
    canvas_w = max(int(math.ceil(canvas_scale * width)), int(math.ceil(max_x - min_x)) + 2 * margin)
    canvas_h = max(int(math.ceil(canvas_scale * height)), int(math.ceil(max_y - min_y)) + 2 * margin)
    centre_x = pan_x + 0.5 * (canvas_w - 1) - 0.5 * (min_x + max_x)
    centre_y = pan_y + 0.5 * (canvas_h - 1) - 0.5 * (min_y + max_y)
    canvas = dead_leaves(canvas_h, canvas_w, generator, texture_strength=0.2, dtype=dtype)
    zeros = torch.zeros_like(t)
    canvas_homo_frame = _translation(centre_x, centre_y) @ _rotation_scale(zeros, zoom) @ _translation(
        torch.full_like(t, -frame_cx), torch.full_like(t, -frame_cy))
    frame_homo_canvas = torch.linalg.inv(canvas_homo_frame)

    if num_objects is None:
        n_objects = int(torch.randint(1, 3, [1], generator=generator, device=device).item())
    else:
        n_objects = num_objects
    if n_objects < 0:
        raise ValueError(f"num_objects must be >= 0, got {n_objects}")
    sprites: List[Tensor] = []
    canvas_homo_sprites: List[Tensor] = []
    for _ in range(n_objects):
        size = max(4, int(round(float(_uniform([1], 0.12, 0.25, generator, device, torch.float64).item())
                                * min(height, width))))
        rgb = dead_leaves(size, size, generator, n_shapes=40, min_radius_frac=0.05, texture_strength=0.2,
                          dtype=dtype)
        coords = torch.linspace(-1.0, 1.0, size, device=device, dtype=dtype)
        radius2 = coords[None, :] ** 2 + coords[:, None] ** 2
        square = torch.maximum(coords[None, :].abs(), coords[:, None].abs())
        round_shape = bool((torch.rand([1], generator=generator, device=device) < 0.5).item())
        alpha = (radius2 <= 1.0) if round_shape else (square <= 0.95)
        sprites.append(torch.cat([rgb * alpha.to(dtype), alpha.to(dtype)[None]], 0))  # premultiplied RGBA
        frame_size = torch.tensor([width, height], device=device, dtype=dtype)
        amp = _uniform([2], 0.15, 0.35, generator, device, dtype) * frame_size
        omega = 2.0 * math.pi / _uniform([2], 60.0, 200.0, generator, device, dtype)
        phi = _uniform([2], 0.0, 2.0 * math.pi, generator, device, dtype)
        spin = _uniform([1], -0.02, 0.02, generator, device, dtype)
        pos_x = centre_x + amp[0] * torch.sin(omega[0] * t + phi[0])
        pos_y = centre_y + amp[1] * torch.sin(omega[1] * t + phi[1])
        half = (size - 1) / 2.0
        canvas_homo_sprites.append(
            _translation(pos_x, pos_y) @ _rotation_scale(spin * t, torch.ones_like(t))
            @ _translation(torch.full_like(t, -half), torch.full_like(t, -half)))

    return canvas, frame_homo_canvas, sprites, canvas_homo_sprites


def _render_scene_chunk(canvas: Tensor, frame_homo_canvas: Tensor, sprites: List[Tensor],
                        canvas_homo_sprites: List[Tensor], start: int, stop: int, height: int,
                        width: int) -> Tensor:
    """Frames ``start..stop-1`` ``(stop - start, 3, H, W)`` of a scene made by :func:`_scene_setup`."""
    homo = frame_homo_canvas[start:stop]
    count = stop - start
    frame = warp_perspective(canvas[None].expand(count, 3, canvas.shape[1], canvas.shape[2]), homo,
                             (height, width), mode="bilinear", padding_mode="border", align_corners=True)
    for i in range(len(sprites)):
        sprite = sprites[i]
        rgba = warp_perspective(sprite[None].expand(count, 4, sprite.shape[1], sprite.shape[2]),
                                homo @ canvas_homo_sprites[i][start:stop], (height, width),
                                mode="bilinear", padding_mode="zeros", align_corners=True)
        frame = frame * (1.0 - rgba[:, 3:4]) + rgba[:, :3]
    return frame.clamp(0.0, 1.0)


def render_scene_video(num_frames: int, height: int, width: int, generator: torch.Generator,
                       pan_px_per_frame: Tuple[float, float] = (0.5, 0.2), zoom_amplitude: float = 0.03,
                       zoom_period_frames: float = 150.0, num_objects: Optional[int] = None,
                       canvas_scale: float = 1.5, dtype: torch.dtype = torch.float32) -> Tensor:
    """A stable "camera" clip of a procedural scene: a smooth pan and a gentle zoom over a textured canvas.

    The canvas is a :func:`dead_leaves` image at least ``canvas_scale`` times the frame, grown if needed so
    that the whole camera path stays inside it. The camera window of frame ``t`` is centred at
    ``c0 + t * pan_px_per_frame`` (canvas pixels) and zooms by ``exp(zoom_amplitude * sin(2 pi t / period))``;
    this is the intentional camera motion a stabiliser must keep. Each of the ``num_objects`` small textured
    objects (random 1-2 when ``None``) moves on its own smooth Lissajous path and turns slowly in the scene.

    Args:
        num_frames: number of frames ``T``.
        height: frame height ``H`` in pixels.
        width: frame width ``W`` in pixels.
        generator: the source of randomness; the clip is made on its device.
        pan_px_per_frame: camera pan ``(dx, dy)`` in pixels per frame.
        zoom_amplitude: amplitude of the log of the zoom factor.
        zoom_period_frames: period of the zoom oscillation, in frames.
        num_objects: number of independently moving objects; ``None`` draws 1 or 2.
        canvas_scale: smallest canvas size as a multiple of the frame size.
        dtype: floating-point dtype of the result.

    Returns:
        ``(T, 3, H, W)`` RGB frames in ``[0, 1]``.
    """
    canvas, frame_homo_canvas, sprites, canvas_homo_sprites = _scene_setup(
        num_frames, height, width, generator, pan_px_per_frame, zoom_amplitude, zoom_period_frames, num_objects,
        canvas_scale, dtype)
    frames: List[Tensor] = []
    chunk = 16
    for start in range(0, num_frames, chunk):
        stop = min(start + chunk, num_frames)
        frames.append(_render_scene_chunk(canvas, frame_homo_canvas, sprites, canvas_homo_sprites, start, stop,
                                          height, width))
    return torch.cat(frames, 0)


class SceneStream(NamedTuple):
    """A procedural stable clip rendered lazily, with its camera motion (:func:`render_scene_video_stream`).

    Attributes:
        frames: iterator over consecutive ``(B, 3, H, W)`` chunks of the clip, RGB in ``[0, 1]``.
        frame_homo_canvas: ``(T, 3, 3)`` float64, maps canvas pixels to the pixels of frame ``t``.
        prev_homo_cur: ``(T - 1, 3, 3)`` float64, the camera's inter-frame motion: element ``t`` maps pixels
            of frame ``t + 1`` to frame ``t``. It is the motion of the background; the moving objects move
            on their own.
    """

    frames: Iterator[Tensor]
    frame_homo_canvas: Tensor
    prev_homo_cur: Tensor


def _scene_chunks(canvas: Tensor, frame_homo_canvas: Tensor, sprites: List[Tensor],
                  canvas_homo_sprites: List[Tensor], height: int, width: int,
                  chunk_size: int) -> Iterator[Tensor]:
    num_frames = frame_homo_canvas.shape[0]
    for start in range(0, num_frames, chunk_size):
        stop = min(start + chunk_size, num_frames)
        yield _render_scene_chunk(canvas, frame_homo_canvas, sprites, canvas_homo_sprites, start, stop, height,
                                  width)


def render_scene_video_stream(num_frames: int, height: int, width: int, generator: torch.Generator,
                              pan_px_per_frame: Tuple[float, float] = (0.5, 0.2), zoom_amplitude: float = 0.03,
                              zoom_period_frames: float = 150.0, num_objects: Optional[int] = None,
                              canvas_scale: float = 1.5, dtype: torch.dtype = torch.float32,
                              chunk_size: int = 16) -> SceneStream:
    """:func:`render_scene_video` rendered chunk by chunk, with the camera's true motion.

    Takes the same arguments (``num_frames`` to ``dtype``: see :func:`render_scene_video`) and draws the same
    random numbers (all of them at once, before the first chunk is rendered), so concatenating the chunks gives
    exactly ``render_scene_video(...)``; only the canvas and ``chunk_size`` frames are in memory at a time.

    Args:
        chunk_size: most frames per yielded chunk.

    Returns:
        :class:`SceneStream`: the chunk iterator and the camera homographies.
    """
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    canvas, frame_homo_canvas, sprites, canvas_homo_sprites = _scene_setup(
        num_frames, height, width, generator, pan_px_per_frame, zoom_amplitude, zoom_period_frames, num_objects,
        canvas_scale, dtype)
    camera = frame_homo_canvas.double()
    prev_homo_cur = camera[:-1] @ torch.linalg.inv(camera[1:])
    frames = _scene_chunks(canvas, frame_homo_canvas, sprites, canvas_homo_sprites, height, width, chunk_size)
    return SceneStream(frames, camera, prev_homo_cur)


class DeadLeaves(nn.Module):
    """Module form of :func:`dead_leaves`: stores the shape and texture settings.

    Example:
        >>> make = DeadLeaves(n_shapes=300)
        >>> make(64, 80, torch.Generator().manual_seed(0)).shape
        torch.Size([3, 64, 80])
    """

    def __init__(self, n_shapes: Optional[int] = None, min_radius_frac: float = 0.02,
                 max_radius_frac: float = 0.5, rect_prob: float = 0.3, line_prob: float = 0.05,
                 texture_strength: float = 0.15, antialias: bool = True) -> None:
        super().__init__()
        self.n_shapes = n_shapes
        self.min_radius_frac = float(min_radius_frac)
        self.max_radius_frac = float(max_radius_frac)
        self.rect_prob = float(rect_prob)
        self.line_prob = float(line_prob)
        self.texture_strength = float(texture_strength)
        self.antialias = bool(antialias)

    def forward(self, height: int, width: int, generator: torch.Generator) -> Tensor:
        return dead_leaves(height, width, generator, self.n_shapes, self.min_radius_frac,
                           self.max_radius_frac, self.rect_prob, self.line_prob, self.texture_strength,
                           self.antialias)


class RandomImage(nn.Module):
    """Module form of :func:`random_image`: stores the mixture weights and the effect probability."""

    def __init__(self, dead_leaves_weight: float = 0.6, clouds_weight: float = 0.2,
                 gradient_weight: float = 0.2, augment_prob: float = 0.15) -> None:
        super().__init__()
        self.dead_leaves_weight = float(dead_leaves_weight)
        self.clouds_weight = float(clouds_weight)
        self.gradient_weight = float(gradient_weight)
        self.augment_prob = float(augment_prob)

    def forward(self, height: int, width: int, generator: torch.Generator) -> Tensor:
        return random_image(height, width, generator, self.dead_leaves_weight, self.clouds_weight,
                            self.gradient_weight, self.augment_prob)


class PhotometricAugment(nn.Module):
    """Module form of :func:`photometric_augment`: stores the effect probabilities.

    Example:
        >>> augment = PhotometricAugment(p_blur=1.0)
        >>> pair = torch.rand(1, 2, 3, 32, 32)  # one group: both images get the same blur
        >>> augment(pair, torch.Generator().manual_seed(0)).shape
        torch.Size([1, 2, 3, 32, 32])
    """

    def __init__(self, p_color: float = 0.2, p_low_contrast: float = 0.2, p_dark: float = 0.2,
                 p_low_texture: float = 0.1, p_blur: float = 0.2, p_noise: float = 0.2) -> None:
        super().__init__()
        self.p_color = float(p_color)
        self.p_low_contrast = float(p_low_contrast)
        self.p_dark = float(p_dark)
        self.p_low_texture = float(p_low_texture)
        self.p_blur = float(p_blur)
        self.p_noise = float(p_noise)

    def forward(self, images: Tensor, generator: torch.Generator) -> Tensor:
        return photometric_augment(images, generator, self.p_color, self.p_low_contrast, self.p_dark,
                                   self.p_low_texture, self.p_blur, self.p_noise)


class SceneVideo(nn.Module):
    """Module form of :func:`render_scene_video`: stores the camera-motion and scene settings."""

    def __init__(self, pan_px_per_frame: Tuple[float, float] = (0.5, 0.2), zoom_amplitude: float = 0.03,
                 zoom_period_frames: float = 150.0, num_objects: Optional[int] = None,
                 canvas_scale: float = 1.5) -> None:
        super().__init__()
        self.pan_px_per_frame = (float(pan_px_per_frame[0]), float(pan_px_per_frame[1]))
        self.zoom_amplitude = float(zoom_amplitude)
        self.zoom_period_frames = float(zoom_period_frames)
        self.num_objects = num_objects
        self.canvas_scale = float(canvas_scale)

    def forward(self, num_frames: int, height: int, width: int, generator: torch.Generator) -> Tensor:
        return render_scene_video(num_frames, height, width, generator, self.pan_px_per_frame,
                                  self.zoom_amplitude, self.zoom_period_frames, self.num_objects,
                                  self.canvas_scale)
