"""The STN's localisation network (thesis Ch. 4): two frames in, 8 motion parameters out."""


import copy
from typing import List, Tuple

import torch
import torch.nn.functional as F
from kornia.geometry.transform import warp_perspective
from torch import Tensor, nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from stn_stab.geometry import (
    axis_affine,
    normalized_corners,
    normalized_from_pixel_matrix,
    pixel_from_normalized_matrix,
)

NET_HEIGHT = 120
NET_WIDTH = 160
PARAMETERIZATIONS = ("corners", "matrix")


def center_crop_box(height: int, width: int, aspect: float = 4.0 / 3.0) -> Tuple[int, int, int, int]:
    """The largest centred box ``(top, left, box_h, box_w)`` of the given aspect ratio (w / h).

    Thesis Fig. 4.3: frames are centre-cropped to the network's aspect ratio, then scaled, so that the
    network never sees anisotropically stretched content.
    """
    if width >= height * aspect:
        box_h = height
        box_w = int(round(height * aspect))
    else:
        box_w = width
        box_h = int(round(width / aspect))
    top = (height - box_h) // 2
    left = (width - box_w) // 2
    return top, left, box_h, box_w


def prepare_frames(frames: Tensor) -> Tensor:
    """Bring frames to the network's input: centre crop to 4:3, area-resize to 120x160, grey, standardise.

    Args:
        frames: ``(B, C, H, W)`` float in [0, 1], C = 1 or 3.

    Returns:
        ``(B, 1, 120, 160)`` zero-mean, unit-variance grey images (per image), which makes the network
        robust to dark and low-contrast frames.
    """
    if frames.dim() != 4:
        raise ValueError(f"frames must have shape (B, C, H, W), got {frames.shape}")
    net_height, net_width = 120, 160  # NET_HEIGHT, NET_WIDTH: TorchScript can't read module globals
    height, width = frames.shape[-2], frames.shape[-1]
    top, left, box_h, box_w = center_crop_box(height, width)
    x = frames[:, :, top:top + box_h, left:left + box_w]
    if x.shape[1] == 3:
        weights = torch.tensor([0.299, 0.587, 0.114], dtype=x.dtype, device=x.device)
        x = (x * weights.view(1, 3, 1, 1)).sum(dim=1, keepdim=True)
    elif x.shape[1] != 1:
        raise ValueError(f"frames must have 1 or 3 channels, got {x.shape[1]}")
    if box_h != net_height or box_w != net_width:
        x = F.interpolate(x, size=[net_height, net_width], mode="bilinear", align_corners=False,
                          antialias=box_h > net_height)
    mean = x.mean(dim=(2, 3), keepdim=True)
    std = x.std(dim=(2, 3), keepdim=True)
    return (x - mean) / (std + 1e-3)


def crop_normalized_to_frame_pixels(ref_homo_cur_norm: Tensor, height: int, width: int) -> Tensor:
    """Map homographies in the network's normalised crop coordinates to full-frame pixel coordinates.

    Args:
        ref_homo_cur_norm: ``(B, 3, 3)`` acting on normalised coordinates of the centred 4:3 crop.
        height: full frame height in pixels.
        width: full frame width in pixels.

    Returns:
        ``(B, 3, 3)`` the same motion acting on pixel coordinates of the full frame.
    """
    net_height, net_width = 120, 160  # NET_HEIGHT, NET_WIDTH: TorchScript can't read module globals
    top, left, box_h, box_w = center_crop_box(height, width)
    # Normalised coordinates are those of the 160x120 network image (align_corners=True: -1 / +1 at the
    # corner pixel centres); the resize from the crop uses align_corners=False (pixel edges align), so
    # crop pixel = s * (net pixel + 0.5) - 0.5 with s = box / net size.
    sx = box_w / float(net_width)
    sy = box_h / float(net_height)
    pix_from_norm = axis_affine(sx * (net_width - 1) / 2.0, left + sx * net_width / 2.0 - 0.5,
                                sy * (net_height - 1) / 2.0, top + sy * net_height / 2.0 - 0.5, ref_homo_cur_norm)
    norm_from_pix = torch.linalg.inv(pix_from_norm)
    return pix_from_norm @ ref_homo_cur_norm @ norm_from_pix


def _norm_to_net_pixels(homo_norm: Tensor) -> Tensor:
    """Normalised -> 160x120 network-pixel coordinates."""
    return pixel_from_normalized_matrix(120, 160, homo_norm) @ homo_norm @ normalized_from_pixel_matrix(
        120, 160, homo_norm)


def _conv_block(in_ch: int, out_ch: int, stride: int, kernel: int = 3) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_ch, out_ch, kernel, stride=stride, padding=kernel // 2, bias=False),
        nn.BatchNorm2d(out_ch),
        nn.ReLU(inplace=True),
    )


class LocalizationNet(nn.Module):
    r"""Localisation network of the STN: predicts the motion aligning ``cur`` to ``ref``.

    Both frames are centre-cropped to 4:3, scaled to 160x120, converted to grey and standardised
    (:func:`prepare_frames`), stacked as two channels and passed through a small VGG-like CNN whose
    spatially-resolved features are regressed to 8 numbers by a fully connected head.

    The 8 outputs are, by ``parameterization``:

    * ``"corners"``: displacements (x, y) of the 4 crop corners (TL, TR, BR, BL) from ``cur`` to ``ref``
      in normalised coordinates, divided by ``output_scale``;
    * ``"matrix"``: the thesis's 8 entries of ``ref_homo_cur_norm - I`` divided by ``output_scale``.

    Args:
        parameterization: ``"corners"`` or ``"matrix"``.
        widths: channels of the four resolution stages.
        hidden: width of the fully connected layer.
        output_scale: fixed scale of the raw outputs so that targets are O(1) for hand-held jitter.
    """

    parameterization: str
    output_scale: float

    def __init__(self, parameterization: str = "corners", widths: List[int] = [16, 32, 64, 96],  # noqa: B006
                 hidden: int = 256, output_scale: float = 0.1) -> None:
        super().__init__()
        if parameterization not in PARAMETERIZATIONS:
            raise ValueError(f"parameterization must be one of {PARAMETERIZATIONS}, got {parameterization!r}")
        if len(widths) != 4:
            raise ValueError(f"widths must list 4 stage widths, got {widths}")
        self.parameterization = parameterization
        self.output_scale = float(output_scale)
        c1, c2, c3, c4 = widths
        self.features = nn.Sequential(
            _conv_block(2, c1, stride=2, kernel=5),   # 60 x 80
            _conv_block(c1, c1, stride=1),
            _conv_block(c1, c2, stride=2),            # 30 x 40
            _conv_block(c2, c2, stride=1),
            _conv_block(c2, c3, stride=2),            # 15 x 20
            _conv_block(c3, c3, stride=1),
            _conv_block(c3, c4, stride=2),            # 8 x 10
            _conv_block(c4, c4, stride=1),
        )
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(c4 * 8 * 10, hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, 8),
        )
        # start at the identity motion
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)

    @torch.jit.export
    def forward_prepared(self, ref_prepared: Tensor, cur_prepared: Tensor) -> Tensor:
        """Raw outputs ``(B, 8)`` for inputs already passed through :func:`prepare_frames`."""
        # channels-last: oneDNN's CPU convolutions run faster on it; the same values, as the layout does not
        # change the logical order
        x = torch.cat([ref_prepared, cur_prepared], dim=1).contiguous(memory_format=torch.channels_last)
        return self.head(self.features(x))

    def forward(self, ref: Tensor, cur: Tensor) -> Tensor:
        """Predict the raw 8 parameters.

        Args:
            ref: ``(B, C, H, W)`` reference frames, float in [0, 1], any size.
            cur: ``(B, C, H, W)`` frames to align to ``ref``.

        Returns:
            ``(B, 8)`` raw outputs; :meth:`to_homography` turns them into ``ref_homo_cur_norm``.
        """
        if ref.shape != cur.shape:
            raise ValueError(f"ref and cur must have the same shape, got {ref.shape} and {cur.shape}")
        return self.forward_prepared(prepare_frames(ref), prepare_frames(cur))

    @torch.jit.export
    def estimate(self, ref_prepared: Tensor, cur_prepared: Tensor, refine_iterations: int = 0) -> Tensor:
        """``ref_homo_cur_norm`` ``(B, 3, 3)`` from prepared inputs ``(B, 1, 120, 160)``.

        With ``refine_iterations > 0`` the estimate is refined iteratively (as in IC-STN): ``cur`` is warped
        by the current estimate, the network estimates the residual motion, and the two are composed:
        ``ref_homo_cur = ref_homo_warped @ warped_homo_cur``. (A method, not a free function taking the
        module, so that differently sized networks script in one process.)
        """
        ref_homo_cur = self.to_homography(self.forward_prepared(ref_prepared, cur_prepared))
        for _ in range(refine_iterations):
            warped = warp_perspective(cur_prepared, _norm_to_net_pixels(ref_homo_cur), (120, 160),
                                      mode="bilinear", padding_mode="zeros", align_corners=True)
            ref_homo_warped = self.to_homography(self.forward_prepared(ref_prepared, warped))
            ref_homo_cur = ref_homo_warped @ ref_homo_cur
        return ref_homo_cur

    @torch.jit.export
    def to_homography(self, raw: Tensor) -> Tensor:
        """Raw outputs ``(B, 8)`` to ``ref_homo_cur_norm`` ``(B, 3, 3)`` in normalised crop coordinates."""
        return raw_to_homography(raw, self.parameterization, self.output_scale)

    @torch.jit.export
    def from_homography(self, ref_homo_cur_norm: Tensor) -> Tensor:
        """Training targets: the raw outputs ``(B, 8)`` that stand for ``ref_homo_cur_norm``."""
        return homography_to_raw(ref_homo_cur_norm, self.parameterization, self.output_scale)


def fold_batch_norms(net: LocalizationNet, inplace: bool = False) -> LocalizationNet:
    """An inference copy of ``net`` (or ``net`` itself, with ``inplace``): each BatchNorm folded into the convolution
    before it.

    In eval mode a BatchNorm is an affine map per channel, so ``conv`` then ``bn`` is one convolution with
    scaled weights and a bias (``torch.nn.utils.fusion.fuse_conv_bn_eval``); the BatchNorm becomes an identity.
    The same outputs up to float rounding, from the running statistics, without the BatchNorms' share of the
    motion pass's time. For inference only: the copy is in eval mode and has no BatchNorm left to train.
    ``net`` itself is not changed unless ``inplace`` (which saves the copy's time at a command-line run's
    start-up).

    Raises:
        TypeError: ``net`` is not a :class:`LocalizationNet`.
    """
    if not isinstance(net, LocalizationNet):
        raise TypeError(f"net must be a LocalizationNet, got {type(net).__name__}")
    folded = (net if inplace else copy.deepcopy(net)).eval()
    for block in folded.features:
        conv, norm = block[0], block[1]
        if isinstance(conv, nn.Conv2d) and isinstance(norm, nn.BatchNorm2d):
            block[0] = fuse_conv_bn_eval(conv, norm)
            block[1] = nn.Identity()
    return folded


def raw_to_homography(raw: Tensor, parameterization: str, output_scale: float) -> Tensor:
    """Decode network outputs ``(B, 8)`` into normalised homographies ``(B, 3, 3)``."""
    values = raw * output_scale
    if parameterization == "corners":
        src = normalized_corners(values.dtype, values.device).unsqueeze(0).expand(values.shape[0], 4, 2)
        dst = src + values.reshape(-1, 4, 2)
        return _perspective_from_corners(src, dst)
    eye = torch.eye(3, dtype=values.dtype, device=values.device).reshape(1, 9)
    flat = torch.cat([values, torch.zeros_like(values[:, :1])], dim=1) + eye
    return flat.reshape(-1, 3, 3)


def homography_to_raw(ref_homo_cur_norm: Tensor, parameterization: str, output_scale: float) -> Tensor:
    """Encode normalised homographies ``(B, 3, 3)`` as network targets ``(B, 8)``."""
    h = ref_homo_cur_norm / ref_homo_cur_norm[:, 2:3, 2:3]
    if parameterization == "corners":
        src = normalized_corners(h.dtype, h.device).unsqueeze(0).expand(h.shape[0], 4, 2)
        ones = torch.ones_like(src[..., :1])
        mapped = torch.cat([src, ones], dim=-1) @ h.transpose(1, 2)
        dst = mapped[..., :2] / mapped[..., 2:3]
        return (dst - src).reshape(-1, 8) / output_scale
    eye = torch.eye(3, dtype=h.dtype, device=h.device)
    return (h - eye).reshape(-1, 9)[:, :8] / output_scale


def _perspective_from_corners(src: Tensor, dst: Tensor) -> Tensor:
    """Scriptable DLT for 4 point pairs ``(B, 4, 2)``: the homography mapping ``src`` onto ``dst``."""
    x, y = src[..., 0], src[..., 1]
    u, v = dst[..., 0], dst[..., 1]
    zeros = torch.zeros_like(x)
    ones = torch.ones_like(x)
    rows_u = torch.stack([x, y, ones, zeros, zeros, zeros, -u * x, -u * y], dim=-1)
    rows_v = torch.stack([zeros, zeros, zeros, x, y, ones, -v * x, -v * y], dim=-1)
    a = torch.cat([rows_u, rows_v], dim=1)                       # (B, 8, 8)
    b = torch.cat([u, v], dim=1).unsqueeze(-1)                   # (B, 8, 1)
    h = torch.linalg.solve(a, b).squeeze(-1)
    h = torch.cat([h, torch.ones_like(h[:, :1])], dim=1)
    return h.reshape(-1, 3, 3)
