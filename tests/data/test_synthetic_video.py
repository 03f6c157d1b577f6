import warnings

import cv2
import numpy as np
import pytest
import torch
from kornia.geometry.transform import warp_perspective

from stn_stab.data.jitter import random_shake_path
from stn_stab.data.procedural import fractal_noise, render_scene_video
from stn_stab.data.synthetic_video import (
    SyntheticPair,
    UndoShake,
    UnsteadyVideo,
    crop_window,
    make_unsteady_video,
    shake_frames,
    undo_shake,
)
from stn_stab.geometry import check_homography, similarity_to_homography

pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:FutureWarning")


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _geometry_scriptable() -> bool:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        try:
            torch.jit.script(similarity_to_homography)
            torch.jit.script(check_homography)
        except Exception:  # any compile error means "not scriptable"
            return False
    return True


needs_scriptable_geometry = pytest.mark.skipif(
    not _geometry_scriptable(), reason="stn_stab.geometry does not compile under TorchScript yet")


@pytest.fixture(scope="module")
def clip() -> torch.Tensor:
    return render_scene_video(6, 48, 64, gen(0), num_objects=1).double()


@pytest.fixture(scope="module")
def strong_shake() -> torch.Tensor:
    return random_shake_path(6, gen(1), max_angle_deg=3.0, max_shift_frac=0.05, max_log_scale=0.04,
                             smoothing_alpha=1.0, dtype=torch.float64)


def smooth_clip(frames: int, height: int, width: int) -> torch.Tensor:
    fields = fractal_noise(height, width, gen(2), batch_size=3 * frames, spectral_exponent=4.5,
                           dtype=torch.float64)
    return 0.5 + 0.1 * fields.view(frames, 3, height, width)


class TestCropWindow:
    def test_ten_percent(self):
        assert crop_window(240, 320, 0.1) == (12, 16, 216, 288)

    def test_even_sizes(self):
        for height, width in [(241, 319), (100, 101), (37, 53)]:
            top, left, out_h, out_w = crop_window(height, width, 0.1)
            assert out_h % 2 == 0 and out_w % 2 == 0
            assert out_h <= 0.9 * height and out_w <= 0.9 * width
            assert abs((height - out_h) - 2 * top) <= 1 and abs((width - out_w) - 2 * left) <= 1

    def test_no_crop(self):
        assert crop_window(37, 53, 0.0) == (0, 0, 37, 53)

    def test_errors(self):
        with pytest.raises(ValueError):
            crop_window(10, 10, 1.0)
        with pytest.raises(ValueError):
            crop_window(10, 10, -0.1)
        with pytest.raises(ValueError):
            crop_window(2, 2, 0.9)


class TestMakeUnsteadyVideo:
    def test_shapes(self, clip, strong_shake):
        pair = make_unsteady_video(clip, strong_shake)
        assert isinstance(pair, SyntheticPair)
        assert pair.unstable.shape == pair.ground_truth.shape == (6, 3, 42, 56)
        assert pair.shaky_homo_stable.shape == pair.shaky_homo_stable_cropped.shape == (6, 3, 3)
        torch.testing.assert_close(pair.shake, strong_shake, rtol=0, atol=0)

    def test_ground_truth_is_the_cropped_stable_clip(self, clip, strong_shake):
        pair = make_unsteady_video(clip, strong_shake, crop_ratio=0.1)
        top, left, out_h, out_w = crop_window(48, 64, 0.1)
        torch.testing.assert_close(pair.ground_truth, clip[..., top:top + out_h, left:left + out_w],
                                   rtol=0, atol=0)

    def test_matches_opencv_warp(self, clip, strong_shake):
        pair = make_unsteady_video(clip, strong_shake, crop_ratio=0.0)
        for t in range(clip.shape[0]):
            frame = clip[t].permute(1, 2, 0).numpy()
            expected = cv2.warpPerspective(frame, pair.shaky_homo_stable[t].numpy(), (64, 48),
                                           flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            actual = pair.unstable[t].permute(1, 2, 0).numpy()
            interior = (slice(5, -5), slice(5, -5))
            # OpenCV quantises its bilinear weights to 1/32 pixel, hence the tolerance
            np.testing.assert_allclose(actual[interior], expected[interior], atol=0.02)
            assert np.abs(actual[interior] - expected[interior]).mean() < 2e-3
        assert (pair.unstable - clip).abs().mean() > 0.02

    def test_cropped_homography_relates_the_cropped_frames(self, clip, strong_shake):
        pair = make_unsteady_video(clip, strong_shake, crop_ratio=0.2)
        rewarped = warp_perspective(pair.ground_truth, pair.shaky_homo_stable_cropped, (38, 50),
                                    align_corners=True)
        valid = warp_perspective(torch.ones_like(pair.ground_truth), pair.shaky_homo_stable_cropped, (38, 50),
                                 align_corners=True) > 1 - 1e-9
        assert float(valid.double().mean()) > 0.6
        torch.testing.assert_close(rewarped[valid], pair.unstable[valid], atol=1e-9, rtol=0)

    def test_direction_of_the_shake(self):
        frames = torch.zeros(1, 1, 20, 40, dtype=torch.float64)
        frames[0, 0, 10, 20] = 1.0
        shake = torch.tensor([[0.0, 0.0, 0.1, -0.1]], dtype=torch.float64)  # +4 px right, -2 px up
        pair = make_unsteady_video(frames, shake, crop_ratio=0.0)
        assert pair.unstable[0, 0, 8, 24] == pytest.approx(1.0)

    def test_black_borders_without_crop(self, clip):
        shake = torch.tensor([[0.0, 0.0, 0.1, 0.1]], dtype=torch.float64).expand(6, 4)
        pair = make_unsteady_video(clip, shake, crop_ratio=0.0)
        assert pair.unstable.shape == clip.shape
        assert float(pair.unstable[..., :4, :].abs().max()) == 0.0
        torch.testing.assert_close(pair.shaky_homo_stable_cropped, pair.shaky_homo_stable)

    def test_generator_draws_the_default_path(self, clip):
        pair = make_unsteady_video(clip, gen(3))
        expected = random_shake_path(6, gen(3), dtype=torch.float64)
        torch.testing.assert_close(pair.shake, expected, rtol=0, atol=0)
        explicit = make_unsteady_video(clip, expected)
        torch.testing.assert_close(pair.unstable, explicit.unstable, rtol=0, atol=0)

    def test_gradcheck(self):
        frames = torch.rand(2, 1, 7, 9, generator=gen(4), dtype=torch.float64, requires_grad=True)
        shake = (0.02 * torch.rand(2, 4, generator=gen(5), dtype=torch.float64)).requires_grad_()
        assert torch.autograd.gradcheck(lambda f, s: make_unsteady_video(f, s, 0.2).unstable, (frames, shake))

    def test_module_matches_function(self, clip, strong_shake):
        expected = make_unsteady_video(clip, strong_shake, 0.2)
        for actual, want in zip(UnsteadyVideo(0.2)(clip, strong_shake), expected, strict=True):
            torch.testing.assert_close(actual, want, rtol=0, atol=0)

    @needs_scriptable_geometry
    def test_script(self, clip, strong_shake):
        scripted = torch.jit.script(UnsteadyVideo(0.2))
        expected = make_unsteady_video(clip, strong_shake, 0.2)
        for actual, want in zip(scripted(clip, strong_shake), expected, strict=True):
            torch.testing.assert_close(actual, want, rtol=0, atol=0)

    def test_errors(self, clip, strong_shake):
        with pytest.raises(TypeError):
            make_unsteady_video(clip.to(torch.uint8), strong_shake)
        with pytest.raises(TypeError):
            make_unsteady_video(clip.numpy(), strong_shake)
        with pytest.raises(ValueError):
            make_unsteady_video(clip[0], strong_shake)
        with pytest.raises(ValueError):
            make_unsteady_video(clip, strong_shake[:3])
        with pytest.raises(ValueError):
            make_unsteady_video(clip, strong_shake[:, :3])
        with pytest.raises(TypeError):
            make_unsteady_video(clip, strong_shake.long())
        with pytest.raises(ValueError):
            make_unsteady_video(clip, strong_shake, crop_ratio=1.0)
        with pytest.raises(ValueError):
            UnsteadyVideo(crop_ratio=-0.5)


class TestShakeFrames:
    def test_streaming_equals_batch(self, clip, strong_shake):
        batch = make_unsteady_video(clip, strong_shake)
        # single frames and batches of several frames, mixed
        items = [clip[0], clip[1:3], clip[3], clip[4:6]]
        streamed = list(shake_frames(iter(items), strong_shake))
        assert [s.unstable.shape[0] for s in streamed] == [1, 2, 1, 2]
        for field, want in zip(SyntheticPair(*(torch.cat(f) for f in zip(*streamed, strict=True))), batch,
                               strict=True):
            torch.testing.assert_close(field, want, rtol=0, atol=0)

    def test_longer_path_is_fine(self, clip):
        shake = random_shake_path(100, gen(6), dtype=torch.float64)
        streamed = list(shake_frames([clip], shake))
        assert len(streamed) == 1
        torch.testing.assert_close(streamed[0].shake, shake[:6], rtol=0, atol=0)

    def test_errors(self, clip, strong_shake):
        with pytest.raises(ValueError, match="more frames"):
            list(shake_frames([clip, clip], strong_shake))
        with pytest.raises(ValueError, match="frame size"):
            list(shake_frames([clip[:2], clip[2:4, :, :40]], strong_shake))
        with pytest.raises(TypeError):
            list(shake_frames([clip[0].numpy()], strong_shake))
        with pytest.raises(TypeError):
            list(shake_frames([clip], strong_shake.numpy()))
        with pytest.raises(ValueError):
            list(shake_frames([clip], strong_shake[:, :2]))


class TestUndoShake:
    def test_recovers_the_ground_truth(self, strong_shake):
        frames = smooth_clip(6, 48, 64)
        pair = make_unsteady_video(frames, strong_shake, crop_ratio=0.1)
        restored = undo_shake(pair.unstable, pair.shaky_homo_stable_cropped)
        assert restored.shape == pair.ground_truth.shape
        # where the content survived both warps (the shake pushed the rest out of the crop)
        ones = make_unsteady_video(torch.ones_like(frames), strong_shake, crop_ratio=0.1)
        valid = undo_shake(ones.unstable, ones.shaky_homo_stable_cropped) > 1 - 1e-9
        assert float(valid.double().mean()) > 0.6
        error = ((restored - pair.ground_truth)[valid] ** 2).mean()
        assert float(error) < 1e-4
        assert float(((pair.unstable - pair.ground_truth) ** 2).mean()) > 10 * float(error)

    def test_identity(self, clip):
        torch.testing.assert_close(undo_shake(clip, torch.eye(3, dtype=torch.float64).expand(6, 3, 3)), clip)

    def test_gradcheck(self):
        frames = torch.rand(1, 2, 6, 8, generator=gen(7), dtype=torch.float64, requires_grad=True)
        homography = torch.eye(3, dtype=torch.float64)[None] + 0.02 * torch.rand(
            1, 3, 3, generator=gen(8), dtype=torch.float64)
        homography.requires_grad_()
        assert torch.autograd.gradcheck(undo_shake, (frames, homography))

    def test_module_matches_function(self, clip, strong_shake):
        pair = make_unsteady_video(clip, strong_shake)
        torch.testing.assert_close(UndoShake()(pair.unstable, pair.shaky_homo_stable_cropped),
                                   undo_shake(pair.unstable, pair.shaky_homo_stable_cropped), rtol=0, atol=0)

    @needs_scriptable_geometry
    def test_script(self, clip, strong_shake):
        pair = make_unsteady_video(clip, strong_shake)
        scripted = torch.jit.script(UndoShake())
        torch.testing.assert_close(scripted(pair.unstable, pair.shaky_homo_stable_cropped),
                                   undo_shake(pair.unstable, pair.shaky_homo_stable_cropped), rtol=0, atol=0)

    def test_errors(self, clip):
        eye = torch.eye(3, dtype=torch.float64).expand(6, 3, 3)
        with pytest.raises(ValueError):
            undo_shake(clip, eye[:2])
        with pytest.raises(ValueError):
            undo_shake(clip, torch.zeros(6, 3, 3, dtype=torch.float64))
        with pytest.raises(ValueError):
            undo_shake(clip[0], eye)
        with pytest.raises(TypeError):
            undo_shake(clip, eye.long())
        with pytest.raises(TypeError):
            undo_shake(clip.long(), eye)
