"""Procedural clips with independently moving objects: the camera motion they report is the true one."""

import cv2
import numpy as np
import pytest
import torch

from stn_stab.data.moving_objects import (
    motion_from_frame_homo_canvas,
    near_still_shake,
    object_pixel_share,
    render_moving_objects_video,
    shake_clip,
)


def _background_residual(prev: torch.Tensor, cur: torch.Tensor, prev_homo_cur: np.ndarray,
                         keep: np.ndarray) -> float:
    """Mean |prev - cur warped into prev| over ``keep``, with OpenCV's warp (dst(x) = src(M^-1 x), M = H)."""
    h, w = prev.shape[-2:]
    cur_np = cur.permute(1, 2, 0).numpy().astype(np.float32)
    warped = cv2.warpPerspective(cur_np, prev_homo_cur, (w, h), flags=cv2.INTER_LINEAR)
    return float(np.abs(warped - prev.permute(1, 2, 0).numpy())[keep].mean())


class TestNearStillShake:
    def test_tilt_speed_and_shape(self):
        g = torch.Generator().manual_seed(0)
        shake = near_still_shake(50, 120, 160, g, tilt_px_per_frame=0.5, max_angle_deg=0.0, max_shift_frac=0.0,
                                 max_log_scale=0.0)
        assert shake.shape == (50, 3, 3) and shake.dtype == torch.float64
        speed = (shake[1:, 1, 2] - shake[:-1, 1, 2]).abs()
        assert float(speed.max()) <= 0.5 + 1e-9 and float(speed.max()) > 0.45
        assert float(speed[0]) < 0.05 and float(speed[-1]) < 0.05  # eased at both ends

    def test_errors(self):
        with pytest.raises(ValueError):
            near_still_shake(1, 10, 10, torch.Generator())
        with pytest.raises(ValueError):
            near_still_shake(5, 10, 10, torch.Generator(), tilt_px_per_frame=-1.0)


class TestRenderMovingObjects:
    def test_known_motion_matches_the_background(self):
        # a stronger shake than the default, so that every pair moves well past the interpolation's residual
        clip = render_moving_objects_video(12, 72, 128, torch.Generator().manual_seed(3), coverage=0.2,
                                           num_objects=2, max_shift_frac=0.03, max_angle_deg=1.0,
                                           smoothing_alpha=1.0)
        assert clip.frames.shape == (12, 3, 72, 128) and clip.prev_homo_cur.shape == (11, 3, 3)
        border = np.zeros((72, 128), dtype=bool)
        border[6:-6, 6:-6] = True
        for t in range(11):
            keep = border & ((clip.object_mask[t, 0] + clip.object_mask[t + 1, 0]) < 1e-3).numpy()
            true = _background_residual(clip.frames[t], clip.frames[t + 1], clip.prev_homo_cur[t].numpy(), keep)
            none = _background_residual(clip.frames[t], clip.frames[t + 1], np.eye(3), keep)
            inverse = _background_residual(clip.frames[t], clip.frames[t + 1],
                                           np.linalg.inv(clip.prev_homo_cur[t].numpy()), keep)
            # the true motion aligns the background up to interpolation; no motion or the wrong direction do not
            assert true < 0.02, (t, true)
            assert none > 2.0 * true and inverse > 2.0 * true, (t, true, none, inverse)

    def test_objects_cover_the_share_asked_and_move(self):
        clip = render_moving_objects_video(30, 90, 160, torch.Generator().manual_seed(1), coverage=0.3,
                                           num_objects=3)
        mean_share, _ = object_pixel_share(clip)
        assert 0.2 < mean_share < 0.35
        assert bool(clip.moving.any()) and not bool(clip.moving.all())
        # where no object moves, the whole frame follows the camera
        t = int(torch.nonzero(~clip.moving)[0])
        border = np.zeros((90, 160), dtype=bool)
        border[6:-6, 6:-6] = True
        assert _background_residual(clip.frames[t], clip.frames[t + 1], clip.prev_homo_cur[t].numpy(),
                                    border) < 0.012

    def test_no_objects_and_low_texture(self):
        clip = render_moving_objects_video(4, 40, 64, torch.Generator().manual_seed(0), num_objects=0,
                                           low_texture=True)
        assert float(clip.object_mask.max()) == 0.0 and not bool(clip.moving.any())
        assert float(clip.frames.std()) < 0.1

    def test_motion_from_camera_path(self):
        shake = near_still_shake(6, 40, 60, torch.Generator().manual_seed(0))
        motion = motion_from_frame_homo_canvas(shake)
        # x_2 = F_2 X and x_3 = F_3 X: prev_homo_cur[2] F_3 = F_2 up to scale
        composed = motion[2] @ shake[3]
        difference = composed / composed[2, 2] - shake[2] / shake[2, 2, 2]
        assert float(difference.abs().max()) < 1e-9, difference
        assert float(motion[:, 2, 2].sub(1.0).abs().max()) < 1e-12

    def test_errors(self):
        with pytest.raises(ValueError):
            render_moving_objects_video(4, 40, 64, torch.Generator(), coverage=0.9)
        with pytest.raises(ValueError):
            render_moving_objects_video(4, 8, 64, torch.Generator())


class TestShakeClip:
    def test_motion_of_a_still_clip(self):
        g = torch.Generator().manual_seed(0)
        still = render_moving_objects_video(2, 90, 120, g, num_objects=0, tilt_px_per_frame=0.0,
                                            max_angle_deg=0.0, max_shift_frac=0.0, max_log_scale=0.0).frames
        frames = still[:1].repeat(5, 1, 1, 1)
        shake = near_still_shake(5, 90, 120, torch.Generator().manual_seed(1), max_shift_frac=0.02)
        out = shake_clip(frames, shake, 0.1)
        assert out.frames.shape[0] == 5 and out.prev_homo_cur.shape == (4, 3, 3)
        keep = np.zeros(out.frames.shape[-2:], dtype=bool)
        keep[6:-6, 6:-6] = True
        for t in range(4):
            true = _background_residual(out.frames[t], out.frames[t + 1], out.prev_homo_cur[t].numpy(), keep)
            none = _background_residual(out.frames[t], out.frames[t + 1], np.eye(3), keep)
            assert true < 0.02 and none > 2.0 * true, (true, none)
