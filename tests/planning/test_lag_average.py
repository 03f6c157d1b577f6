import warnings

import numpy as np
import pytest
import torch
from torch import Tensor

from stn_stab.planning import LagAveragePlanner
from stn_stab.planning.lag_average import lag_weights

from .test_camera_path import HEIGHT, WIDTH, random_homographies


def lagged_motion(num: int, window: int, seed: int = 0) -> tuple:
    """Random ``past_homo_cur`` ``(T, n, 3, 3)`` (identity where frame t - lag doesn't exist) and ``valid``."""
    homo = random_homographies(num * window, seed=seed).reshape(num, window, 3, 3)
    homo = homo * 1.5                                   # h33 != 1: the planner must normalise
    lags = torch.arange(1, window + 1)
    valid = torch.arange(num)[:, None] - lags[None, :] >= 0
    homo[~valid] = torch.eye(3, dtype=homo.dtype)
    return homo, valid


def weighted_mean_np(homo: np.ndarray, valid: np.ndarray, weights: np.ndarray, lags: int) -> np.ndarray:
    """Loop reference: per frame, the weighted mean of the h33-normalised homographies of its valid lags."""
    out = np.empty((homo.shape[0], 3, 3))
    for t in range(homo.shape[0]):
        acc, total = np.zeros((3, 3)), 0.0
        for k in range(lags):
            if valid[t, k]:
                acc += weights[k] * homo[t, k] / homo[t, k, 2, 2]
                total += weights[k]
        out[t] = acc / total if total > 0 else np.eye(3)
    return out


class TestLagAveragePlanner:
    def test_mean_by_hand(self):
        # frame 2 with lags 1, 2 (and lag 3 missing): the mean of its two homographies
        homo, valid = lagged_motion(3, 3)
        out = LagAveragePlanner(3, "mean")(homo, valid, HEIGHT, WIDTH)
        h1, h2 = homo[2, 0] / homo[2, 0, 2, 2], homo[2, 1] / homo[2, 1, 2, 2]
        torch.testing.assert_close(out[2], 0.5 * (h1 + h2))
        torch.testing.assert_close(out[1], homo[1, 0] / homo[1, 0, 2, 2])

    @pytest.mark.parametrize("window", [1, 4, 7])
    def test_mean_reference(self, window):
        homo, valid = lagged_motion(10, window, seed=window)
        out = LagAveragePlanner(window, "mean")(homo, valid, HEIGHT, WIDTH)
        expected = weighted_mean_np(homo.numpy(), valid.numpy(), np.ones(window), window)
        np.testing.assert_allclose(out.numpy(), expected, atol=1e-12)

    @pytest.mark.parametrize("weighting", ["mean", "ewma"])
    def test_dual_is_mean_of_n_and_half_n(self, weighting):
        homo, valid = lagged_motion(9, 6, seed=1)
        dual = LagAveragePlanner(6, weighting, dual=True)(homo, valid, HEIGHT, WIDTH)
        long_term = LagAveragePlanner(6, weighting)(homo, valid, HEIGHT, WIDTH)
        short_term = LagAveragePlanner(3, weighting)(homo[:, :3], valid[:, :3], HEIGHT, WIDTH)
        torch.testing.assert_close(dual, 0.5 * (long_term + short_term))
        assert not torch.allclose(dual, long_term)

    def test_ewma_weights_decay(self):
        weights = lag_weights(5, "ewma", torch.float64, torch.device("cpu"))
        alpha = 2.0 / 6.0
        torch.testing.assert_close(weights, torch.tensor([(1 - alpha) ** k for k in range(5)], dtype=torch.float64))
        assert bool((weights[1:] < weights[:-1]).all())
        torch.testing.assert_close(lag_weights(5, "mean", torch.float64, torch.device("cpu")),
                                   torch.ones(5, dtype=torch.float64))

    def test_ewma_reference(self):
        homo, valid = lagged_motion(8, 5, seed=2)
        out = LagAveragePlanner(5, "ewma")(homo, valid, HEIGHT, WIDTH)
        weights = (1.0 - 2.0 / 6.0) ** np.arange(5)
        np.testing.assert_allclose(out.numpy(), weighted_mean_np(homo.numpy(), valid.numpy(), weights, 5),
                                   atol=1e-12)

    @pytest.mark.parametrize("weighting", ["mean", "ewma"])
    @pytest.mark.parametrize("model", ["homography", "translation"])
    def test_first_frame_identity(self, weighting, model):
        homo, valid = lagged_motion(4, 3)
        out = LagAveragePlanner(3, weighting, model=model)(homo, valid, HEIGHT, WIDTH)
        torch.testing.assert_close(out[0], torch.eye(3, dtype=torch.float64))

    def test_translation_model(self):
        homo, valid = lagged_motion(6, 4, seed=3)
        out = LagAveragePlanner(4, "ewma", model="translation")(homo, valid, HEIGHT, WIDTH)
        eye = torch.eye(3, dtype=torch.float64)
        torch.testing.assert_close(out[:, :2, :2], eye[:2, :2].expand(6, 2, 2))
        torch.testing.assert_close(out[:, 2], eye[2].expand(6, 3))
        # the translation is the weighted mean of the image centre's displacements
        centre = np.array([(WIDTH - 1) / 2.0, (HEIGHT - 1) / 2.0, 1.0])
        weights = (1.0 - 2.0 / 5.0) ** np.arange(4)
        for t in range(1, 6):
            moved = [(h @ centre)[:2] / (h @ centre)[2] - centre[:2] for h in homo[t, :t].numpy()]
            w = weights[:min(t, 4)]
            expected = (np.stack(moved[:4]) * w[:, None]).sum(0) / w.sum()
            np.testing.assert_allclose(out[t, :2, 2].numpy(), expected, atol=1e-10)

    def test_pure_translations_average_exactly(self):
        shifts = torch.tensor([[[2.0, -1.0], [4.0, 3.0]]], dtype=torch.float64).repeat(3, 1, 1)
        homo = torch.eye(3, dtype=torch.float64).repeat(3, 2, 1, 1)
        homo[..., :2, 2] = shifts
        valid = torch.tensor([[False, False], [True, False], [True, True]])
        out = LagAveragePlanner(2, "mean", model="translation")(homo, valid, HEIGHT, WIDTH)
        torch.testing.assert_close(out[:, :2, 2], torch.tensor([[0.0, 0.0], [2.0, -1.0], [3.0, 1.0]],
                                                               dtype=torch.float64))

    def test_lags(self):
        assert LagAveragePlanner(5).lags == [1, 2, 3, 4, 5]

    def test_errors(self):
        with pytest.raises(ValueError, match="window"):
            LagAveragePlanner(0)
        with pytest.raises(ValueError, match="weighting"):
            LagAveragePlanner(3, "median")
        with pytest.raises(ValueError, match="model"):
            LagAveragePlanner(3, model="similarity")

    @pytest.mark.parametrize("model", ["homography", "translation"])
    def test_gradcheck(self, model):
        homo, valid = lagged_motion(4, 3, seed=4)
        planner = LagAveragePlanner(3, "ewma", dual=True, model=model)
        assert torch.autograd.gradcheck(lambda h: planner(h, valid, HEIGHT, WIDTH),
                                        (homo.requires_grad_(True),), eps=1e-6, atol=1e-6)

    @pytest.mark.parametrize("model", ["homography", "translation"])
    def test_scripted_equals_eager(self, model):
        planner = LagAveragePlanner(4, "ewma", dual=True, model=model)
        homo, valid = lagged_motion(6, 4, seed=5)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            scripted = torch.jit.script(planner)
        out: Tensor = scripted(homo, valid, HEIGHT, WIDTH)
        torch.testing.assert_close(out, planner(homo, valid, HEIGHT, WIDTH))
