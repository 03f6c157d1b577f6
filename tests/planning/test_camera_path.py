import math
import warnings

import numpy as np
import pytest
import torch

from stn_stab.planning.camera_path import accumulate_path, chain_lags, homographies_from_path, path_from_homographies

HEIGHT, WIDTH = 48, 64       # not square: catches mixed-up x / y normalisations


def _script(fn):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        return torch.jit.script(fn)


def random_homographies(num: int, seed: int = 0, perspective: float = 1e-4) -> torch.Tensor:
    """Near-identity pixel homographies ``(num, 3, 3)`` with a bit of everything (float64)."""
    gen = torch.Generator().manual_seed(seed)
    h = torch.eye(3, dtype=torch.float64).repeat(num, 1, 1)
    h[:, :2, :2] += 0.02 * torch.randn(num, 2, 2, generator=gen, dtype=torch.float64)
    h[:, :2, 2] += 3.0 * torch.randn(num, 2, generator=gen, dtype=torch.float64)
    h[:, 2, :2] += perspective * torch.randn(num, 2, generator=gen, dtype=torch.float64)
    return h


def similarity_np(log_scale: float, angle: float, dx: float, dy: float) -> np.ndarray:
    """Pixel similarity about the image centre: rotate/scale about it, then move it by (dx, dy)."""
    cx, cy = (WIDTH - 1) / 2.0, (HEIGHT - 1) / 2.0
    s = math.exp(log_scale)
    rot = np.array([[s * math.cos(angle), -s * math.sin(angle), 0.0],
                    [s * math.sin(angle), s * math.cos(angle), 0.0],
                    [0.0, 0.0, 1.0]])
    to_centre = np.array([[1.0, 0.0, -cx], [0.0, 1.0, -cy], [0.0, 0.0, 1.0]])
    from_centre = np.array([[1.0, 0.0, cx + dx], [0.0, 1.0, cy + dy], [0.0, 0.0, 1.0]])
    return from_centre @ rot @ to_centre


class TestAccumulatePath:
    def test_against_numpy_loop(self):
        prev_homo_cur = random_homographies(12)
        expected = [np.eye(3)]
        acc = np.eye(3)
        for h in prev_homo_cur.numpy():
            acc = acc @ h
            acc = acc / acc[2, 2]
            expected.append(acc)
        out = accumulate_path(prev_homo_cur)
        assert out.shape == (13, 3, 3)
        np.testing.assert_allclose(out.numpy(), np.stack(expected), atol=1e-12)

    def test_maps_every_frame_to_frame_zero(self):
        # a scene point seen at p0 in frame 0 is at p_t = (first_homo_cur[t])^-1 p0 in frame t; chaining the
        # frame-to-frame motion back must land on p0
        prev_homo_cur = random_homographies(6, seed=1)
        first_homo_cur = accumulate_path(prev_homo_cur)
        p0 = torch.tensor([10.0, 20.0, 1.0], dtype=torch.float64)
        for t in range(1, 7):
            p_t = torch.linalg.solve(first_homo_cur[t], p0)
            back = p_t
            for k in range(t - 1, -1, -1):
                back = prev_homo_cur[k] @ back
            torch.testing.assert_close(back[:2] / back[2], p0[:2], atol=1e-9, rtol=0.0)

    def test_single_frame(self):
        out = accumulate_path(torch.zeros(0, 3, 3))
        torch.testing.assert_close(out, torch.eye(3)[None])

    def test_gradcheck(self):
        prev_homo_cur = random_homographies(4).requires_grad_(True)
        assert torch.autograd.gradcheck(accumulate_path, (prev_homo_cur,), eps=1e-6, atol=1e-6)

    def test_scripted_equals_eager(self):
        prev_homo_cur = random_homographies(5)
        torch.testing.assert_close(_script(accumulate_path)(prev_homo_cur), accumulate_path(prev_homo_cur))


class TestChainLags:
    @staticmethod
    def lag_one_column(num: int, seed: int = 0) -> torch.Tensor:
        # element t maps frame t to frame t - 1; element 0 is unused (made non-identity to prove it)
        return random_homographies(num, seed=seed)

    def test_equals_the_motion_between_the_frames(self):
        prev_homo_cur = self.lag_one_column(25)
        first_homo_cur = accumulate_path(prev_homo_cur[1:])  # frame t -> frame 0
        past_homo_cur, valid = chain_lags(prev_homo_cur, [1, 4, 20])
        assert past_homo_cur.shape == (25, 3, 3, 3) and valid.shape == (25, 3)
        for t in range(25):
            for i, lag in enumerate([1, 4, 20]):
                if t < lag:
                    assert not valid[t, i] and torch.equal(past_homo_cur[t, i], torch.eye(3, dtype=torch.float64))
                    continue
                expected = torch.linalg.inv(first_homo_cur[t - lag]) @ first_homo_cur[t]
                torch.testing.assert_close(past_homo_cur[t, i], expected / expected[2, 2], atol=1e-10, rtol=0.0)
                assert valid[t, i]

    def test_lag_one_is_the_input(self):
        prev_homo_cur = self.lag_one_column(6, seed=2)
        prev_homo_cur = prev_homo_cur / prev_homo_cur[:, 2:3, 2:3]
        past_homo_cur, valid = chain_lags(prev_homo_cur, [1])
        torch.testing.assert_close(past_homo_cur[1:, 0], prev_homo_cur[1:])
        assert valid[:, 0].tolist() == [False] + [True] * 5

    def test_errors(self):
        with pytest.raises(ValueError, match="T, 3, 3"):
            chain_lags(torch.zeros(0, 3, 3), [1])
        with pytest.raises(ValueError, match="lags"):
            chain_lags(torch.eye(3).repeat(4, 1, 1), [0, 1])
        with pytest.raises(ValueError, match="lags"):
            chain_lags(torch.eye(3).repeat(4, 1, 1), [])

    def test_gradcheck(self):
        prev_homo_cur = self.lag_one_column(5).requires_grad_(True)
        assert torch.autograd.gradcheck(lambda h: chain_lags(h, [1, 2, 3])[0], (prev_homo_cur,), eps=1e-6,
                                        atol=1e-6)

    def test_scripted_equals_eager(self):
        prev_homo_cur = self.lag_one_column(7)
        scripted = _script(chain_lags)(prev_homo_cur, [2, 5])
        eager = chain_lags(prev_homo_cur, [2, 5])
        torch.testing.assert_close(scripted[0], eager[0])
        assert torch.equal(scripted[1], eager[1])


class TestPathParameterisation:
    def test_translation_round_trip(self):
        shifts = torch.tensor([[0.0, 0.0], [3.5, -2.0], [-10.25, 7.0]], dtype=torch.float64)
        homo = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1)
        homo[:, :2, 2] = shifts
        path = path_from_homographies(homo, "translation", HEIGHT, WIDTH)
        assert path.shape == (3, 2)
        torch.testing.assert_close(path, shifts, atol=1e-12, rtol=0.0)
        torch.testing.assert_close(homographies_from_path(path, "translation", HEIGHT, WIDTH), homo,
                                   atol=1e-12, rtol=0.0)

    def test_translation_is_the_centre_displacement(self):
        # a rotation about the centre leaves the centre in place: no translation
        rot = torch.from_numpy(similarity_np(0.0, 0.05, 0.0, 0.0))[None]
        torch.testing.assert_close(path_from_homographies(rot, "translation", HEIGHT, WIDTH),
                                   torch.zeros(1, 2, dtype=torch.float64), atol=1e-10, rtol=0.0)

    @pytest.mark.parametrize("params", [(0.0, 0.0, 0.0, 0.0), (0.03, -0.02, 4.0, -1.5), (-0.1, 0.3, -7.0, 9.0)])
    def test_similarity_round_trip(self, params):
        homo = torch.from_numpy(similarity_np(*params))[None]
        path = path_from_homographies(homo, "similarity", HEIGHT, WIDTH)
        assert path.shape == (1, 4)
        torch.testing.assert_close(path[0], torch.tensor(params, dtype=torch.float64), atol=1e-10, rtol=0.0)
        torch.testing.assert_close(homographies_from_path(path, "similarity", HEIGHT, WIDTH), homo,
                                   atol=1e-10, rtol=0.0)

    def test_one_degree_rotation(self):
        rot = torch.from_numpy(similarity_np(0.0, math.radians(1.0), 0.0, 0.0))[None].float()
        log_scale, angle, dx, dy = path_from_homographies(rot, "similarity", HEIGHT, WIDTH)[0].tolist()
        assert angle == pytest.approx(0.01745, abs=1e-5)
        assert abs(log_scale) < 1e-6 and abs(dx) < 1e-4 and abs(dy) < 1e-4

    def test_homography_round_trip(self):
        homo = random_homographies(7, seed=3)
        homo = homo / homo[:, 2:3, 2:3]
        path = path_from_homographies(homo, "homography", HEIGHT, WIDTH)
        assert path.shape == (7, 8)
        torch.testing.assert_close(homographies_from_path(path, "homography", HEIGHT, WIDTH), homo,
                                   atol=1e-10, rtol=0.0)

    def test_homography_identity_is_zero(self):
        eye = torch.eye(3, dtype=torch.float64)[None]
        torch.testing.assert_close(path_from_homographies(eye, "homography", HEIGHT, WIDTH),
                                   torch.zeros(1, 8, dtype=torch.float64))

    def test_unknown_model(self):
        with pytest.raises(ValueError, match="unknown path model"):
            path_from_homographies(torch.eye(3)[None], "affine", HEIGHT, WIDTH)
        with pytest.raises(ValueError, match="unknown path model"):
            homographies_from_path(torch.zeros(1, 6), "affine", HEIGHT, WIDTH)

    @pytest.mark.parametrize("model", ["translation", "similarity", "homography"])
    def test_gradcheck(self, model):
        homo = random_homographies(3, seed=4).requires_grad_(True)
        assert torch.autograd.gradcheck(lambda h: path_from_homographies(h, model, HEIGHT, WIDTH), (homo,),
                                        eps=1e-6, atol=1e-6)
        path = path_from_homographies(homo.detach(), model, HEIGHT, WIDTH).requires_grad_(True)
        assert torch.autograd.gradcheck(lambda p: homographies_from_path(p, model, HEIGHT, WIDTH), (path,),
                                        eps=1e-6, atol=1e-6)

    @pytest.mark.parametrize("model", ["translation", "similarity", "homography"])
    def test_scripted_equals_eager(self, model):
        homo = random_homographies(4, seed=5)
        path = path_from_homographies(homo, model, HEIGHT, WIDTH)
        torch.testing.assert_close(_script(path_from_homographies)(homo, model, HEIGHT, WIDTH), path)
        torch.testing.assert_close(_script(homographies_from_path)(path, model, HEIGHT, WIDTH),
                                   homographies_from_path(path, model, HEIGHT, WIDTH))
