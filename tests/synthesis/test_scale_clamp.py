import math

import numpy as np
import pytest
import torch

from stn_stab.geometry import homography_scale, homography_to_similarity, homography_to_translation
from stn_stab.synthesis import ScaleClamp, scale_clamp

HEIGHT, WIDTH = 48, 64


def similarity(scale: float, degrees: float = 0.0, dx: float = 0.0, dy: float = 0.0) -> np.ndarray:
    """Similarity about the image centre, pixel coordinates."""
    cx, cy = (WIDTH - 1) / 2.0, (HEIGHT - 1) / 2.0
    a, b = scale * math.cos(math.radians(degrees)), scale * math.sin(math.radians(degrees))
    return np.array([[a, -b, cx - a * cx + b * cy + dx], [b, a, cy - b * cx - a * cy + dy], [0, 0, 1.0]])


def sequence(*homographies: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.stack(homographies))[None]  # (1, T, 3, 3) float64


def reference_scale_clamp(homos: np.ndarray, low: float, high: float) -> np.ndarray:
    """numpy reference for one affine sequence ``(T, 3, 3)``: rescale about the centre by ``clamped / s``."""
    cx, cy = (WIDTH - 1) / 2.0, (HEIGHT - 1) / 2.0
    out, prev = [], 1.0
    for homo in homos:
        scale = math.sqrt(abs(np.linalg.det(homo[:2, :2] / homo[2, 2])))
        target = min(max(scale, low * prev), high * prev)
        k = target / scale
        about_centre = np.array([[k, 0, (1 - k) * cx], [0, k, (1 - k) * cy], [0, 0, 1]])
        out.append(homo @ about_centre if target != scale else homo)
        prev = target
    return np.stack(out)


def random_affine_sequence(batch: int, steps: int, seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    homos = [
        [
            similarity(math.exp(rng.normal(0.0, 0.6)), rng.normal(0, 3), rng.normal(0, 4), rng.normal(0, 4))
            for _ in range(steps)
        ]
        for _ in range(batch)
    ]
    out = torch.from_numpy(np.array(homos))
    out[..., :2, :2] += torch.from_numpy(rng.normal(0.0, 0.02, (batch, steps, 2, 2)))  # a little shear
    return out


class TestScaleClamp:
    def test_shape_and_dtype(self):
        homos = torch.eye(3).repeat(2, 5, 1, 1)
        out = scale_clamp(homos, HEIGHT, WIDTH)
        assert out.shape == (2, 5, 3, 3) and out.dtype == torch.float32

    def test_empty_sequence(self):
        assert scale_clamp(torch.zeros(2, 0, 3, 3), HEIGHT, WIDTH).shape == (2, 0, 3, 3)

    def test_within_bounds_unchanged_bit_for_bit(self):
        homos = sequence(*(similarity(s, 2.0, 1.5, -3.0) for s in [1.0, 1.9, 3.7, 2.0, 1.1, 0.6]))
        assert torch.equal(scale_clamp(homos, HEIGHT, WIDTH), homos)

    def test_clamped_scales_follow_the_previous_output(self):
        scales = [3.0, 2.5, 10.0, 0.1, 0.2, 1.0]
        homos = sequence(*(similarity(s, 1.0, 2.0, 3.0) for s in scales))
        out = scale_clamp(homos, HEIGHT, WIDTH)
        # 3 > 2 * 1 -> 2; 2.5 ok; 10 > 2 * 2.5 -> 5; 0.1 < 0.5 * 5 -> 2.5; 0.2 < 1.25 -> 1.25; 1.0 ok
        expected = torch.tensor([2.0, 2.5, 5.0, 2.5, 1.25, 1.0], dtype=torch.float64)
        torch.testing.assert_close(homography_scale(out[0]), expected, atol=1e-12, rtol=0)
        assert torch.equal(out[0, 1], homos[0, 1]) and torch.equal(out[0, 5], homos[0, 5])

    def test_rest_of_motion_unchanged(self):
        homos = sequence(similarity(3.0, 1.0, 4.0, -2.5), similarity(0.2, -2.0, -1.0, 6.0))
        out = scale_clamp(homos, HEIGHT, WIDTH)
        before = homography_to_similarity(homos[0], HEIGHT, WIDTH)
        after = homography_to_similarity(out[0], HEIGHT, WIDTH)
        torch.testing.assert_close(after[:, 1:], before[:, 1:], atol=1e-12, rtol=0)  # angle, dx, dy
        torch.testing.assert_close(after[:, 0], torch.tensor([math.log(2.0), 0.0], dtype=torch.float64))

    def test_projective_scale_is_exact_and_centre_kept(self):
        homo = similarity(2.6, 3.0, 5.0, 1.0)
        homo[2, :2] = [3e-4, -2e-4]
        homos = sequence(homo, homo * 2.0)  # any scalar multiple of a homography is the same homography
        out = scale_clamp(homos, HEIGHT, WIDTH)
        # frame 0 is clamped to 2; frame 1 (2.6) is within 2 * 2 of it and stays
        torch.testing.assert_close(
            homography_scale(out[0]), torch.tensor([2.0, 2.6], dtype=torch.float64), atol=1e-12, rtol=0
        )
        torch.testing.assert_close(
            homography_to_translation(out[0], HEIGHT, WIDTH),
            homography_to_translation(homos[0], HEIGHT, WIDTH),
            atol=1e-10,
            rtol=0,
        )

    def test_matches_numpy_reference(self):
        homos = random_affine_sequence(batch=3, steps=12)
        out = scale_clamp(homos, HEIGHT, WIDTH, low=0.7, high=1.4)
        for b in range(3):
            expected = reference_scale_clamp(homos[b].numpy(), 0.7, 1.4)
            np.testing.assert_allclose(out[b].numpy(), expected, atol=1e-10, rtol=0)
        assert not torch.equal(out, homos)  # some were clamped

    def test_prev_scale_continues_a_chunked_sequence(self):
        homos = random_affine_sequence(batch=2, steps=10, seed=3)
        whole = scale_clamp(homos, HEIGHT, WIDTH)
        first = scale_clamp(homos[:, :4], HEIGHT, WIDTH)
        second = scale_clamp(homos[:, 4:], HEIGHT, WIDTH, prev_scale=homography_scale(first[:, -1]))
        torch.testing.assert_close(torch.cat([first, second], dim=1), whole, atol=1e-12, rtol=0)

    def test_prev_scale_sets_the_first_reference(self):
        homos = sequence(similarity(1.0))
        out = scale_clamp(homos, HEIGHT, WIDTH, prev_scale=torch.tensor([4.0], dtype=torch.float64))
        torch.testing.assert_close(homography_scale(out[0]), torch.tensor([2.0], dtype=torch.float64))

    @pytest.mark.parametrize(
        ("homos", "kwargs", "error"),
        [
            (np.eye(3)[None, None], {}, TypeError),
            (torch.eye(3, dtype=torch.int64)[None, None], {}, TypeError),
            (torch.eye(3)[None], {}, ValueError),
            (torch.eye(3).reshape(1, 1, 1, 3, 3), {}, ValueError),
            (torch.zeros(1, 1, 3, 4), {}, ValueError),
            (torch.full((1, 1, 3, 3), float("nan")), {}, ValueError),
            (torch.diag(torch.tensor([1.0, 0.0, 1.0]))[None, None], {}, ValueError),  # singular
            (torch.eye(3)[None, None], {"height": 0}, ValueError),
            (torch.eye(3)[None, None], {"low": 0.0}, ValueError),
            (torch.eye(3)[None, None], {"low": 2.0, "high": 1.0}, ValueError),
            (torch.eye(3)[None, None], {"prev_scale": [1.0]}, TypeError),
            (torch.eye(3)[None, None], {"prev_scale": torch.ones(1, dtype=torch.int64)}, TypeError),
            (torch.eye(3)[None, None], {"prev_scale": torch.ones(2)}, ValueError),
            (torch.eye(3)[None, None], {"prev_scale": torch.ones(1, 1)}, ValueError),
            (torch.eye(3)[None, None], {"prev_scale": torch.zeros(1)}, ValueError),
        ],
    )
    def test_errors(self, homos, kwargs, error):
        args = {"height": HEIGHT, "width": WIDTH, **kwargs}
        with pytest.raises(error):
            scale_clamp(homos, **args)

    def test_module_rejects_bad_bounds(self):
        with pytest.raises(ValueError):
            ScaleClamp(low=-1.0)
        with pytest.raises(ValueError):
            ScaleClamp(low=3.0, high=2.0)

    def test_gradcheck(self):
        # frames 0 and 2 are clamped (high, then low), 1 and 3 are not; all well away from the boundaries
        homos = sequence(
            similarity(2.6, 1.0, 0.5, 0.2), similarity(3.1, -1.0), similarity(0.9, 2.0, -0.3), similarity(1.2)
        )
        homos[..., 2, :2] = torch.tensor([1e-3, -2e-3], dtype=torch.float64)
        homos.requires_grad_(True)
        prev = torch.tensor([1.1], dtype=torch.float64, requires_grad=True)
        func = lambda h, p: scale_clamp(h, 5, 6, prev_scale=p)  # noqa: E731
        assert torch.autograd.gradcheck(func, (homos, prev))

    def test_module_equals_function(self):
        homos = random_affine_sequence(batch=2, steps=6, seed=1)
        module = ScaleClamp(low=0.8, high=1.25)
        assert torch.equal(
            module(homos, HEIGHT, WIDTH), scale_clamp(homos, HEIGHT, WIDTH, low=0.8, high=1.25)
        )

    @pytest.mark.filterwarnings("ignore::FutureWarning")
    def test_jit_script(self):
        homos = random_affine_sequence(batch=2, steps=6, seed=2).float()
        module = ScaleClamp()
        scripted = torch.jit.script(module)
        torch.testing.assert_close(scripted(homos, HEIGHT, WIDTH), module(homos, HEIGHT, WIDTH))
        prev = torch.tensor([0.5, 3.0])
        torch.testing.assert_close(scripted(homos, HEIGHT, WIDTH, prev), module(homos, HEIGHT, WIDTH, prev))
