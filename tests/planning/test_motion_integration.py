import warnings

import numpy as np
import pytest
import torch

from stn_stab.planning import MotionIntegrationPlanner

from .test_camera_path import HEIGHT, WIDTH, random_homographies, similarity_np
from .test_path_smoothing import lagged, valid_mask


def translations(shifts: np.ndarray) -> torch.Tensor:
    homo = torch.eye(3, dtype=torch.float64).repeat(len(shifts), 1, 1)
    homo[:, :2, 2] = torch.from_numpy(shifts)
    return homo


def integrate_np(v_act: np.ndarray, damping: float) -> np.ndarray:
    """Eq. 2.2 as a loop: V_int(n) = k V_int(n - 1) + V_act(n), V_int(0) = 0."""
    v_int = np.zeros_like(v_act)
    for n in range(1, len(v_act)):
        v_int[n] = damping * v_int[n - 1] + v_act[n]
    return v_int


class TestMotionIntegrationPlanner:
    @pytest.mark.parametrize("damping", [0.0, 0.5, 0.9])
    def test_translation_reference(self, damping):
        rng = np.random.default_rng(0)
        shifts = rng.normal(0.0, 3.0, size=(11, 2))         # prev_homo_cur[t]: frame t + 1 -> t
        out = MotionIntegrationPlanner(damping, "translation")(lagged(translations(shifts)), valid_mask(12),
                                                               HEIGHT, WIDTH)
        assert out.shape == (12, 3, 3)
        v_act = np.concatenate([np.zeros((1, 2)), shifts])   # the motion of frame n, in frame 0's direction
        np.testing.assert_allclose(out[:, :2, 2].numpy(), integrate_np(v_act, damping), atol=1e-10)
        np.testing.assert_allclose(out[:, :2, :2].numpy(), np.broadcast_to(np.eye(2), (12, 2, 2)), atol=1e-12)
        np.testing.assert_allclose(out[:, 2].numpy(), np.broadcast_to([0.0, 0.0, 1.0], (12, 3)), atol=1e-12)

    def test_similarity_integrates_angles(self):
        angles = np.array([0.01, -0.02, 0.015, 0.005])
        prev_homo_cur = torch.from_numpy(np.stack([similarity_np(0.0, a, 0.0, 0.0) for a in angles]))
        out = MotionIntegrationPlanner(0.8, "similarity")(lagged(prev_homo_cur), valid_mask(5), HEIGHT, WIDTH)
        v_int = integrate_np(np.concatenate([[0.0], angles]), 0.8)
        expected = np.stack([similarity_np(0.0, a, 0.0, 0.0) for a in v_int])
        np.testing.assert_allclose(out.numpy(), expected, atol=1e-10)

    def test_first_frame_identity(self):
        shifts = np.ones((3, 2))
        out = MotionIntegrationPlanner()(lagged(translations(shifts)), valid_mask(4), HEIGHT, WIDTH)
        torch.testing.assert_close(out[0], torch.eye(3, dtype=torch.float64))

    def test_errors(self):
        for damping in (-0.1, 1.0, 1.5):
            with pytest.raises(ValueError, match="damping"):
                MotionIntegrationPlanner(damping)
        with pytest.raises(ValueError, match="model"):
            MotionIntegrationPlanner(0.5, "affine")

    @pytest.mark.parametrize("model", ["translation", "similarity", "homography"])
    def test_gradcheck(self, model):
        planner = MotionIntegrationPlanner(0.7, model)
        past_homo_cur = lagged(random_homographies(3, seed=9)).requires_grad_(True)
        valid = valid_mask(4)
        assert torch.autograd.gradcheck(lambda m: planner(m, valid, HEIGHT, WIDTH), (past_homo_cur,),
                                        eps=1e-6, atol=1e-6)

    def test_scripted_equals_eager(self):
        planner = MotionIntegrationPlanner(0.9, "similarity")
        past_homo_cur = lagged(torch.from_numpy(np.stack([similarity_np(0.01, 0.02, 1.0, -2.0)] * 5)))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            scripted = torch.jit.script(planner)
        valid = valid_mask(6)
        torch.testing.assert_close(scripted(past_homo_cur, valid, HEIGHT, WIDTH),
                                   planner(past_homo_cur, valid, HEIGHT, WIDTH))
