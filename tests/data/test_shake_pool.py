import json

import numpy as np
import pytest
import torch

from stn_stab.data.jitter import random_shake_path, shake_to_homography
from stn_stab.data.shake_pool import ShakePool, load_shake_pool, matrices_to_shakes

WIDTH, HEIGHT = 160, 120


@pytest.fixture
def shakes():
    return random_shake_path(5, torch.Generator().manual_seed(0), max_angle_deg=2.0, smoothing_alpha=1.0,
                             dtype=torch.float64)


@pytest.fixture
def matrices(shakes):
    return shake_to_homography(shakes, HEIGHT, WIDTH)


class TestMatricesToShakes:
    def test_inverse_of_shake_to_homography(self, shakes, matrices):
        torch.testing.assert_close(matrices_to_shakes(matrices, HEIGHT, WIDTH), shakes)
        torch.testing.assert_close(matrices_to_shakes(matrices[:, :2], HEIGHT, WIDTH), shakes)
        torch.testing.assert_close(matrices_to_shakes(3.0 * matrices, HEIGHT, WIDTH), shakes)  # scale-free

    def test_nearest_similarity_of_affine(self):
        # a pure shear's nearest similarity about the centre: no rotation, no scale change, no shift
        shear = torch.tensor([[[1.0, 0.1, 0.0], [0.1, 1.0, 0.0]]], dtype=torch.float64)
        cx, cy = (WIDTH - 1) / 2, (HEIGHT - 1) / 2
        shear[0, 0, 2], shear[0, 1, 2] = -0.1 * cy, -0.1 * cx  # keeps the centre in place
        shake = matrices_to_shakes(shear, HEIGHT, WIDTH)[0]
        torch.testing.assert_close(shake, torch.zeros(4, dtype=torch.float64), atol=1e-12, rtol=0)

    def test_same_fractions_for_any_size(self, shakes):
        big = shake_to_homography(shakes, 2 * HEIGHT, 2 * WIDTH)
        torch.testing.assert_close(matrices_to_shakes(big, 2 * HEIGHT, 2 * WIDTH), shakes)

    def test_errors(self, matrices):
        with pytest.raises(TypeError):
            matrices_to_shakes(matrices.numpy(), HEIGHT, WIDTH)
        with pytest.raises(TypeError):
            matrices_to_shakes(matrices.long(), HEIGHT, WIDTH)
        with pytest.raises(ValueError, match="shape"):
            matrices_to_shakes(matrices[0], HEIGHT, WIDTH)
        with pytest.raises(ValueError, match="NaN"):
            matrices_to_shakes(torch.full((1, 3, 3), float("nan"), dtype=torch.float64), HEIGHT, WIDTH)
        mirror = torch.diag(torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64))[None]
        with pytest.raises(ValueError, match="mirrors"):
            matrices_to_shakes(mirror, HEIGHT, WIDTH)
        with pytest.raises(ValueError, match="singular"):
            matrices_to_shakes(torch.zeros(1, 2, 3, dtype=torch.float64), HEIGHT, WIDTH)


class TestLoadShakePool:
    def test_json_2x3_and_3x3(self, tmp_path, shakes, matrices):
        for rows in (matrices[:, :2], matrices):
            path = tmp_path / "pool.json"
            path.write_text(json.dumps({"width": WIDTH, "height": HEIGHT, "matrices": rows.tolist()}))
            pool = load_shake_pool(str(path))
            assert isinstance(pool, ShakePool) and (pool.width, pool.height) == (WIDTH, HEIGHT)
            torch.testing.assert_close(pool.shakes, shakes)
            assert len(pool.md5) == 32
        path.write_text(json.dumps({"size": [WIDTH, HEIGHT], "matrices": matrices.tolist()}))
        torch.testing.assert_close(load_shake_pool(str(path)).shakes, shakes)

    def test_npy_csv_txt(self, tmp_path, shakes, matrices):
        np.save(tmp_path / "pool.npy", matrices[:, :2].reshape(-1, 6).numpy())
        np.save(tmp_path / "pool3.npy", matrices.numpy())
        (tmp_path / "pool.csv").write_text("a,b,c,d,e,f\n" + "\n".join(
            ",".join(repr(v) for v in row) for row in matrices[:, :2].reshape(-1, 6).tolist()) + "\n")
        (tmp_path / "pool.txt").write_text("# measured\n" + "\n".join(
            " ".join(repr(v) for v in row) for row in matrices.reshape(-1, 9).tolist()) + "\n")
        for name in ("pool.npy", "pool3.npy", "pool.csv", "pool.txt"):
            pool = load_shake_pool(str(tmp_path / name), (WIDTH, HEIGHT))
            torch.testing.assert_close(pool.shakes, shakes)
        first = load_shake_pool(str(tmp_path / "pool.csv"), (WIDTH, HEIGHT)).md5
        assert first != load_shake_pool(str(tmp_path / "pool.txt"), (WIDTH, HEIGHT)).md5

    def test_usable_as_pool(self, tmp_path, matrices):
        np.save(tmp_path / "pool.npy", matrices.numpy())
        pool = load_shake_pool(str(tmp_path / "pool.npy"), (WIDTH, HEIGHT))
        path = random_shake_path(20, torch.Generator().manual_seed(1), pool=pool.shakes, smoothing_alpha=1.0)
        assert bool((path[:, None] == pool.shakes[None]).all(-1).any(-1).all())

    def test_errors(self, tmp_path, matrices):
        with pytest.raises(FileNotFoundError):
            load_shake_pool(str(tmp_path / "none.json"))
        (tmp_path / "pool.yaml").write_text("x")
        with pytest.raises(ValueError, match="unsupported"):
            load_shake_pool(str(tmp_path / "pool.yaml"))
        np.save(tmp_path / "pool.npy", matrices.numpy())
        with pytest.raises(ValueError, match="frame size"):
            load_shake_pool(str(tmp_path / "pool.npy"))
        (tmp_path / "bad.json").write_text("{nope")
        with pytest.raises(ValueError, match="JSON"):
            load_shake_pool(str(tmp_path / "bad.json"))
        (tmp_path / "size.json").write_text(json.dumps({"width": 10, "height": 8, "matrices": matrices.tolist()}))
        with pytest.raises(ValueError, match="disagrees"):
            load_shake_pool(str(tmp_path / "size.json"), (WIDTH, HEIGHT))
        (tmp_path / "ragged.csv").write_text("1,0,0,0,1,0\n1,0,0\n")
        with pytest.raises(ValueError, match="different numbers"):
            load_shake_pool(str(tmp_path / "ragged.csv"), (WIDTH, HEIGHT))
        (tmp_path / "five.csv").write_text("1,0,0,0,1\n")
        with pytest.raises(ValueError, match="6 or 9"):
            load_shake_pool(str(tmp_path / "five.csv"), (WIDTH, HEIGHT))
        (tmp_path / "empty.txt").write_text("# nothing\n")
        with pytest.raises(ValueError, match="N >= 1"):
            load_shake_pool(str(tmp_path / "empty.txt"), (WIDTH, HEIGHT))
        (tmp_path / "mirror.csv").write_text("-1,0,0,0,1,0\n")
        with pytest.raises(ValueError, match="mirror.csv: matrix 0"):
            load_shake_pool(str(tmp_path / "mirror.csv"), (WIDTH, HEIGHT))
        with pytest.raises(ValueError, match="positive"):
            load_shake_pool(str(tmp_path / "pool.npy"), (0, HEIGHT))
        (tmp_path / "obj.npy").write_bytes(b"garbage")
        with pytest.raises(ValueError):
            load_shake_pool(str(tmp_path / "obj.npy"), (WIDTH, HEIGHT))
