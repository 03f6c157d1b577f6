import inspect
import math

import cv2
import numpy as np
import pytest
import skimage.data
import torch

from stn_stab.metrics import CroppingRatio, DistortionValue, InterframeTransformationFidelity, StabilityScore
from stn_stab.metrics.functional import (
    camera_path_from_homographies,
    cropping_ratio,
    cropping_ratio_from_homographies,
    distortion_from_homographies,
    distortion_value,
    estimate_consecutive_homographies,
    estimate_homographies,
    interframe_psnr,
    interframe_transformation_fidelity,
    stability_score,
    stability_score_from_path,
)

H, W = 96, 128


def _similarity(scale: float, degrees: float, tx: float = 0.0, ty: float = 0.0) -> torch.Tensor:
    c, s = scale * math.cos(math.radians(degrees)), scale * math.sin(math.radians(degrees))
    return torch.tensor([[c, -s, tx], [s, c, ty], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _warp_about_centre(video: torch.Tensor, linear: np.ndarray) -> torch.Tensor:
    """Apply ``x_out = L (x_in - c) + c`` to every frame (OpenCV, bilinear)."""
    centre = np.array([(W - 1) / 2, (H - 1) / 2])
    affine = np.hstack([linear, (centre - linear @ centre)[:, None]])
    frames = [cv2.warpAffine(f.permute(1, 2, 0).numpy(), affine, (W, H), flags=cv2.INTER_LINEAR)
              for f in video]
    return torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).contiguous()


def _centre_crop_upscaled(video: torch.Tensor, ratio: float) -> torch.Tensor:
    h, w = round(H * ratio), round(W * ratio)
    top, left = (H - h) // 2, (W - w) // 2
    crop = video[:, :, top:top + h, left:left + w]
    return torch.nn.functional.interpolate(crop, size=(H, W), mode="bilinear", align_corners=False)


@pytest.fixture
def unstable(texture, windows):
    """Ten frames of a texture seen by a camera drifting diagonally."""
    return windows(texture(200, 260, seed=5), [(50 + i, 60 + 2 * i) for i in range(10)])


@pytest.fixture
def long_videos(texture, windows):
    """40-frame static, smoothly panning and randomly shaking (+-8 px each frame) windows of one texture."""
    tex = texture(200, 260, seed=6)
    shake = np.random.default_rng(0).integers(-8, 9, size=(40, 2))
    return {
        "static": windows(tex, [(50, 60)] * 40),
        "pan": windows(tex, [(50, 20 + 2 * i) for i in range(40)]),
        "shaky": windows(tex, [(50 + a, 60 + b) for a, b in shake]),
    }


class TestCroppingRatioFromHomographies:
    def test_values(self):
        homographies = torch.stack([_similarity(1.25, 10.0, 5.0, -3.0), _similarity(0.8, 0.0),
                                    torch.eye(3, dtype=torch.float64)])
        torch.testing.assert_close(cropping_ratio_from_homographies(homographies),
                                   torch.tensor([0.8, 1.0, 1.0], dtype=torch.float64))
        # Anisotropic: geometric mean of the axis scales.
        aniso = torch.diag(torch.tensor([4.0, 1.0, 1.0], dtype=torch.float64))
        assert cropping_ratio_from_homographies(aniso).item() == pytest.approx(0.5)

    def test_projective_scale_is_normalised(self):
        assert cropping_ratio_from_homographies(3.0 * _similarity(1.25, 0.0)).item() == pytest.approx(0.8)

    def test_errors(self):
        with pytest.raises(ValueError):
            cropping_ratio_from_homographies(torch.eye(2))
        with pytest.raises(TypeError):
            cropping_ratio_from_homographies(torch.eye(3, dtype=torch.int64))

    def test_gradcheck(self):
        homography = (_similarity(1.3, 5.0) + 0.01 * torch.randn(3, 3, dtype=torch.float64)).requires_grad_()
        assert torch.autograd.gradcheck(cropping_ratio_from_homographies, (homography,))

    def test_jit(self):
        scripted = torch.jit.script(cropping_ratio_from_homographies)
        homographies = torch.stack([_similarity(1.1, 3.0), _similarity(1.4, -7.0)]).float()
        torch.testing.assert_close(scripted(homographies), cropping_ratio_from_homographies(homographies))


class TestDistortionFromHomographies:
    def test_values(self):
        rotation = _similarity(1.0, 30.0)[:2, :2]
        aniso_rotated = torch.eye(3, dtype=torch.float64)
        aniso_rotated[:2, :2] = rotation @ torch.diag(torch.tensor([1.0, 0.8], dtype=torch.float64))
        homographies = torch.stack([
            _similarity(1.3, 25.0, 4.0, 2.0),
            torch.diag(torch.tensor([1.0, 0.8, 1.0], dtype=torch.float64)),
            torch.diag(torch.tensor([0.8, 1.0, 1.0], dtype=torch.float64)),
            aniso_rotated,
        ])
        torch.testing.assert_close(distortion_from_homographies(homographies),
                                   torch.tensor([1.0, 0.8, 0.8, 0.8], dtype=torch.float64))

    def test_against_numpy_eigenvalues_for_symmetric(self):
        affine = np.array([[1.2, 0.3], [0.3, 0.9]])
        eigenvalues = np.sort(np.abs(np.linalg.eigvals(affine)))
        homography = torch.eye(3, dtype=torch.float64)
        homography[:2, :2] = torch.from_numpy(affine)
        expected = eigenvalues[0] / eigenvalues[1]
        assert distortion_from_homographies(homography).item() == pytest.approx(expected)

    def test_gradcheck(self):
        homography = torch.tensor([[1.2, 0.1, 3.0], [0.05, 0.8, -2.0], [1e-4, 2e-4, 1.0]],
                                  dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(distortion_from_homographies, (homography,))

    def test_jit(self):
        scripted = torch.jit.script(distortion_from_homographies)
        homographies = torch.randn(4, 3, 3) + 3 * torch.eye(3)
        torch.testing.assert_close(scripted(homographies), distortion_from_homographies(homographies))


class TestCameraPathFromHomographies:
    def test_translations_and_rotations_accumulate(self):
        steps = torch.stack([_similarity(1.0, 2.0), _similarity(1.0, 3.0), _similarity(1.0, -1.0)])
        path = camera_path_from_homographies(steps)
        assert path.shape == (4, 3)
        torch.testing.assert_close(path[:, 2], torch.tensor([0.0, 2.0, 5.0, 4.0], dtype=torch.float64))
        shifts = torch.stack([_similarity(1.0, 0.0, 1.0, -2.0), _similarity(1.0, 0.0, 3.0, 0.5)])
        torch.testing.assert_close(camera_path_from_homographies(shifts)[:, :2],
                                   torch.tensor([[0.0, 0.0], [1.0, -2.0], [4.0, -1.5]], dtype=torch.float64))

    def test_against_numpy(self):
        rng = np.random.default_rng(0)
        steps = np.stack([np.eye(3) + 0.02 * rng.standard_normal((3, 3)) for _ in range(6)])
        accumulated, expected = np.eye(3), [[0.0, 0.0, 0.0]]
        for step in steps:
            accumulated = step @ accumulated
            normalised = accumulated / accumulated[2, 2]
            expected.append([normalised[0, 2], normalised[1, 2],
                             math.degrees(math.atan2(normalised[1, 0], normalised[0, 0]))])
        torch.testing.assert_close(camera_path_from_homographies(torch.from_numpy(steps)),
                                   torch.tensor(expected, dtype=torch.float64))

    def test_true_rotation_angle(self):
        # A = R(theta) diag(1.2, 0.8): atan2(h10, h00) is theta exactly; atan(h10 / h11) (found in some
        # copies of the reference code) would give atan(1.5 tan(theta)).
        step = torch.eye(3, dtype=torch.float64)
        step[:2, :2] = _similarity(1.0, 4.0)[:2, :2] @ torch.diag(torch.tensor([1.2, 0.8], dtype=torch.float64))
        angle = camera_path_from_homographies(step[None])[1, 2].item()
        assert angle == pytest.approx(4.0, abs=1e-12)
        assert math.degrees(math.atan(step[1, 0].item() / step[1, 1].item())) > 5.9

    def test_errors(self):
        with pytest.raises(ValueError):
            camera_path_from_homographies(torch.eye(3))

    def test_gradcheck(self):
        steps = torch.eye(3, dtype=torch.float64) + 0.05 * torch.randn(3, 3, 3, dtype=torch.float64)
        steps.requires_grad_()
        assert torch.autograd.gradcheck(camera_path_from_homographies, (steps,))

    def test_jit(self):
        scripted = torch.jit.script(camera_path_from_homographies)
        steps = torch.eye(3) + 0.05 * torch.randn(5, 3, 3)
        torch.testing.assert_close(scripted(steps), camera_path_from_homographies(steps))


def _difrint_scores(path: np.ndarray) -> tuple:
    """Translation and rotation scores of the DIFRINT recipe (|fft|^2, drop DC, first half, 5 lowest)."""
    def score(signal):
        energy = np.abs(np.fft.fft(signal)) ** 2
        energy = np.delete(energy, 0)
        energy = energy[: len(energy) // 2]
        return energy[:5].sum() / energy.sum()

    return score(np.sqrt(path[:, 0] ** 2 + path[:, 1] ** 2)), score(path[:, 2])


class TestStabilityScoreFromPath:
    def test_smooth_vs_shaky(self):
        t = torch.arange(60, dtype=torch.float64)
        smooth = torch.stack([3 * t, 10 * torch.sin(2 * math.pi * t / 60), 0.0 * t], dim=-1)
        scores = stability_score_from_path(smooth, eps=0.0 + 1e-12)
        assert scores["translation_y"].item() == pytest.approx(1.0)
        assert scores["rotation"].item() == pytest.approx(1.0)
        # A linear pan is a ramp, whose spectrum decays as 1 / k: about 0.89 of it lies in bins 1..5.
        assert scores["translation"].item() > 0.85
        shaky = smooth.clone()
        shaky[:, 2] = torch.randn(60, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
        shaky_scores = stability_score_from_path(shaky)
        assert shaky_scores["rotation"] < 0.5
        s = shaky_scores
        assert s["stability"] == torch.minimum(s["translation"], s["rotation"])
        assert s["stability"] == s["rotation"]
        assert s["stability_mean"] == 0.5 * (s["translation"] + s["rotation"])
        assert set(s) == {"stability", "stability_mean", "translation", "rotation", "translation_x",
                          "translation_y"}

    def test_against_difrint_recipe(self):
        generator = torch.Generator().manual_seed(3)
        path = torch.randn(41, 3, dtype=torch.float64, generator=generator).cumsum(0)
        path[0] = 0.0
        translation, rotation = _difrint_scores(path.numpy())
        scores = stability_score_from_path(path, eps=0.0)
        assert scores["translation"].item() == pytest.approx(translation, rel=1e-10)
        assert scores["rotation"].item() == pytest.approx(rotation, rel=1e-10)
        assert scores["stability"].item() == pytest.approx(min(translation, rotation), rel=1e-10)
        assert scores["stability_mean"].item() == pytest.approx((translation + rotation) / 2, rel=1e-10)

    def test_magnitude_hides_a_small_shake_across_a_pan(self):
        # What DIFRINT's magnitude does and the per-axis diagnostics do not: shake in y beside a big x pan.
        t = torch.arange(60, dtype=torch.float64)
        shake = torch.randn(60, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
        path = torch.stack([20 * t, shake, 0.0 * t], dim=-1)
        scores = stability_score_from_path(path)
        pan_only = stability_score_from_path(torch.stack([20 * t, 0.0 * t, 0.0 * t], dim=-1))
        assert scores["translation"].item() == pytest.approx(pan_only["translation"].item(), abs=1e-3)
        assert scores["translation_y"] < 0.5

    def test_errors(self):
        with pytest.raises(ValueError):
            stability_score_from_path(torch.zeros(10, 2))
        with pytest.raises(TypeError):
            stability_score_from_path(torch.zeros(10, 3, dtype=torch.int64))

    def test_gradcheck(self):
        path = torch.randn(12, 3, dtype=torch.float64).cumsum(0)
        path[0] = 0.0  # frame 0 of a path from camera_path_from_homographies: the gradient must stay finite
        path.requires_grad_()
        assert torch.autograd.gradcheck(lambda p: stability_score_from_path(p, num_low=2)["stability_mean"],
                                        (path,))
        stability_score_from_path(path)["translation"].backward()
        assert torch.isfinite(path.grad).all()

    def test_jit(self):
        scripted = torch.jit.script(stability_score_from_path)
        path = torch.randn(20, 3)
        for key, value in stability_score_from_path(path).items():
            torch.testing.assert_close(scripted(path, 5, 1e-6)[key], value)


class TestEstimateHomographies:
    def test_known_shift(self, texture, windows):
        tex = texture(200, 260, seed=7)
        unstable = windows(tex, [(50, 60), (52, 61)])
        stabilized = windows(tex, [(50 - 3, 60 + 4), (52 + 2, 61 - 1)])  # content moves by (-4, +3), (+1, -2)
        out_homo_in, valid = estimate_homographies(unstable, stabilized)
        assert valid.all() and out_homo_in.dtype == torch.float64
        centre = torch.tensor([(W - 1) / 2, (H - 1) / 2, 1.0], dtype=torch.float64)
        mapped = out_homo_in @ centre
        torch.testing.assert_close(mapped[:, :2] / mapped[:, 2:] - centre[:2],
                                   torch.tensor([[-4.0, 3.0], [1.0, -2.0]], dtype=torch.float64),
                                   atol=0.1, rtol=0)
        torch.testing.assert_close(out_homo_in[:, :2, :2], torch.eye(2, dtype=torch.float64).expand(2, 2, 2),
                                   atol=1e-2, rtol=0)

    def test_flat_frames_fail(self, unstable):
        flat = torch.full_like(unstable, 0.5)
        out_homo_in, valid = estimate_homographies(unstable, flat)
        assert not valid.any()
        torch.testing.assert_close(out_homo_in, torch.eye(3, dtype=torch.float64).expand(10, 3, 3))
        next_homo_cur, valid = estimate_consecutive_homographies(flat)
        assert next_homo_cur.shape == (9, 3, 3) and not valid.any()

    def test_errors(self, unstable):
        with pytest.raises(ValueError):
            estimate_homographies(unstable, unstable[:-1])
        with pytest.raises(ValueError):
            estimate_homographies(unstable, unstable, detector="surf")
        with pytest.raises(TypeError):
            estimate_homographies(unstable, (unstable * 255).byte())


class TestCroppingRatio:
    def test_identity_is_one(self, unstable):
        out = cropping_ratio(unstable, unstable)
        assert out["cropping_ratio"].item() == pytest.approx(1.0, abs=1e-3)
        assert out["num_failed"].item() == 0

    def test_centre_crop_upscaled(self, unstable):
        out = cropping_ratio(_centre_crop_upscaled(unstable, 0.8), unstable)
        assert out["cropping_ratio"].item() == pytest.approx(0.8, abs=0.01)
        assert out["cropping_ratio_min"].item() <= out["cropping_ratio"].item()
        assert out["cropping_ratio_min"].item() == pytest.approx(0.8, abs=0.02)

    def test_smaller_output_is_resized(self, unstable):
        crop = unstable[:, :, 10:86, 13:115]  # 76 x 102, i.e. ~79.5% of the size
        assert cropping_ratio(crop, unstable)["cropping_ratio"].item() == pytest.approx(0.795, abs=0.01)

    def test_orb(self, windows):
        # ORB needs corners and some resolution: a natural image at 240 x 320.
        image = torch.from_numpy(skimage.data.astronaut()).permute(2, 0, 1).float() / 255.0
        image = torch.nn.functional.interpolate(image[None], size=(300, 400), mode="area")[0]
        big = windows(image, [(20 + 3 * i, 30 + 2 * i) for i in range(3)], height=240, width=320)
        crop = big[:, :, 24:216, 32:288]
        upscaled = torch.nn.functional.interpolate(crop, size=(240, 320), mode="bilinear",
                                                   align_corners=False)
        out = cropping_ratio(upscaled, big, detector="orb")
        assert out["num_failed"].item() == 0
        assert out["cropping_ratio"].item() == pytest.approx(0.8, abs=0.02)

    def test_metric_chunks_equal_functional(self, unstable):
        stabilized = _centre_crop_upscaled(unstable, 0.85)
        expected = cropping_ratio(stabilized, unstable)
        metric = CroppingRatio()
        for s, u in zip(stabilized.split(4), unstable.split(4), strict=True):
            metric.update(s, u)
        out = metric.compute()
        for key in expected:
            torch.testing.assert_close(out[key], expected[key])

    def test_metric_without_valid_frames_is_nan(self, unstable):
        metric = CroppingRatio()
        metric.update(torch.full_like(unstable, 0.5), unstable)
        out = metric.compute()
        assert torch.isnan(out["cropping_ratio"]) and out["num_failed"].item() == 10


class TestDistortionValue:
    def test_similarity_is_one(self, unstable):
        angle = math.radians(8.0)
        linear = 1.1 * np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
        out = distortion_value(_warp_about_centre(unstable, linear), unstable)
        assert out["num_failed"].item() == 0
        assert out["distortion"].item() == pytest.approx(1.0, abs=0.01)
        assert out["distortion_mean"].item() >= out["distortion"].item()

    def test_anisotropic_scale(self, unstable):
        out = distortion_value(_warp_about_centre(unstable, np.diag([1.0, 0.8])), unstable)
        assert out["distortion"].item() == pytest.approx(0.8, abs=0.01)
        assert out["distortion_mean"].item() == pytest.approx(0.8, abs=0.01)

    def test_metric_chunks_equal_functional(self, unstable):
        stabilized = _warp_about_centre(unstable, np.diag([0.9, 1.0]))
        expected = distortion_value(stabilized, unstable)
        metric = DistortionValue()
        for s, u in zip(stabilized.split(3), unstable.split(3), strict=True):
            metric.update(s, u)
        out = metric.compute()
        for key in expected:
            torch.testing.assert_close(out[key], expected[key])


class TestStabilityScore:
    def test_defaults_follow_the_reference_code(self):
        for function in (stability_score, cropping_ratio, distortion_value, estimate_homographies,
                         estimate_consecutive_homographies, StabilityScore, CroppingRatio, DistortionValue):
            assert inspect.signature(function).parameters["ransac_reproj_threshold"].default == 5.0

    def test_reproducible(self, long_videos):
        video = long_videos["shaky"][:15]
        first = stability_score(video)
        cv2.setRNGSeed(987)  # disturb OpenCV's global generator between the runs
        second = stability_score(video)
        for key in first:
            assert torch.equal(first[key], second[key]), key

    def test_static_is_one(self, long_videos):
        out = stability_score(long_videos["static"])
        assert out["stability"].item() == pytest.approx(1.0, abs=1e-3)
        assert out["num_failed"].item() == 0

    def test_shake_is_much_lower(self, long_videos):
        shaky = stability_score(long_videos["shaky"])
        pan = stability_score(long_videos["pan"])
        assert shaky["num_failed"].item() == 0
        # White-noise translation puts on average 5/19 of its energy in the 5 lowest of 19 frequencies.
        assert shaky["stability"].item() < 0.5 and shaky["stability_mean"].item() < 0.6
        assert shaky["translation"].item() < 0.5
        assert shaky["translation_x"].item() < 0.5 and shaky["translation_y"].item() < 0.5
        assert pan["translation_x"].item() > 0.8
        assert pan["stability"].item() > 1.8 * shaky["stability"].item()

    def test_errors(self, unstable):
        with pytest.raises(ValueError):
            stability_score(unstable[:2])
        with pytest.raises(TypeError):
            stability_score(unstable.double().numpy())

    def test_metric_chunks_equal_functional(self, long_videos):
        video = long_videos["shaky"][:20]
        expected = stability_score(video)
        metric = StabilityScore()
        for chunk in video.split(7):
            metric.update(chunk)
        out = metric.compute()
        assert set(out) == set(expected)
        for key in expected:
            torch.testing.assert_close(out[key], expected[key])
        # forward() keeps accumulating across chunks while returning the chunk's own value.
        metric.reset()
        batch_value = metric(video[:10])
        torch.testing.assert_close(batch_value["stability"], stability_score(video[:10])["stability"])
        metric(video[10:])
        torch.testing.assert_close(metric.compute()["stability"], expected["stability"])

    def test_metric_reset_forgets_last_frame(self, long_videos):
        metric = StabilityScore()
        metric.update(long_videos["shaky"][:5])
        metric.reset()
        metric.update(long_videos["static"][:10])
        assert metric.compute()["stability"].item() == pytest.approx(1.0, abs=1e-3)

    def test_metric_too_short(self, unstable):
        metric = StabilityScore()
        metric.update(unstable[:1])
        with pytest.raises(ValueError):
            metric.compute()
        metric.update(unstable[1:2])
        with pytest.raises(ValueError):
            metric.compute()


class TestInterframeTransformationFidelity:
    def test_against_numpy(self, unstable):
        frames = unstable.double().numpy()
        expected = np.mean([10 * np.log10(1.0 / np.mean((frames[i + 1] - frames[i]) ** 2)) for i in range(9)])
        assert interframe_transformation_fidelity(unstable).item() == pytest.approx(expected, rel=1e-5)
        assert interframe_psnr(unstable).shape == (9,)

    def test_static_is_infinite_and_steadier_is_higher(self, long_videos):
        assert math.isinf(interframe_transformation_fidelity(long_videos["static"][:3]).item())
        assert (interframe_transformation_fidelity(long_videos["pan"][:10])
                > interframe_transformation_fidelity(long_videos["shaky"][:10]))

    def test_errors(self, unstable):
        with pytest.raises(ValueError):
            interframe_transformation_fidelity(unstable[:1])
        with pytest.raises(TypeError):
            interframe_transformation_fidelity(unstable.long())

    def test_gradcheck(self):
        video = torch.rand(3, 1, 4, 4, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(interframe_transformation_fidelity, (video,))

    def test_metric_chunks_equal_functional(self, unstable):
        metric = InterframeTransformationFidelity()
        for chunk in unstable.split(3):
            metric.update(chunk)
        torch.testing.assert_close(metric.compute(), interframe_transformation_fidelity(unstable))
        metric.reset()
        with pytest.raises(ValueError):
            metric.compute()
