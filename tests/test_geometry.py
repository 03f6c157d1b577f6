import math

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from kornia.geometry.transform import homography_warp as kornia_homography_warp

from stn_stab import geometry

HEIGHT, WIDTH = 36, 50


def random_homographies(batch: int, seed: int = 0, perspective: float = 1e-4) -> torch.Tensor:
    """``(B, 3, 3)`` float64 pixel homographies near the identity, with shifts of a few pixels."""
    gen = torch.Generator().manual_seed(seed)
    noise = torch.randn(batch, 3, 3, generator=gen, dtype=torch.float64)
    homos = torch.eye(3, dtype=torch.float64) + 0.05 * noise
    homos[:, :2, 2] = 3.0 * noise[:, :2, 2]
    homos[:, 2, :2] = perspective * noise[:, 2, :2]
    homos[:, 2, 2] = 1.0
    return homos


def similarity_about_centre(scale: float, degrees: float, dx: float, dy: float) -> torch.Tensor:
    """Hand-built pixel similarity: rotate by ``degrees`` and scale about the centre, then shift."""
    cx, cy = (WIDTH - 1) / 2.0, (HEIGHT - 1) / 2.0
    a, b = scale * math.cos(math.radians(degrees)), scale * math.sin(math.radians(degrees))
    return torch.tensor(
        [[a, -b, cx - a * cx + b * cy + dx], [b, a, cy - b * cx - a * cy + dy], [0.0, 0.0, 1.0]],
        dtype=torch.float64,
    )


def normalisation_matrix(height: int, width: int) -> torch.Tensor:
    """Pixel -> [-1, 1] (align_corners=True), written out by hand."""
    return torch.tensor(
        [[2.0 / (width - 1), 0.0, -1.0], [0.0, 2.0 / (height - 1), -1.0], [0.0, 0.0, 1.0]],
        dtype=torch.float64,
    )


def smooth_image(height: int, width: int) -> np.ndarray:
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    return (0.5 + 0.3 * np.sin(x / 7.0) * np.cos(y / 9.0)).astype(np.float32)


BAD_HOMOGRAPHIES = [
    (np.eye(3), TypeError),
    (torch.eye(3, dtype=torch.int64), TypeError),
    (torch.eye(4), ValueError),
    (torch.ones(3), ValueError),
    (torch.tensor([[1.0, 0.0, float("nan")], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), ValueError),
    (torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, float("inf")]]), ValueError),
    (torch.tensor([[1.0, 2.0, 0.0], [2.0, 4.0, 0.0], [0.0, 0.0, 1.0]]), ValueError),  # singular
]


class TestCheckHomography:
    @pytest.mark.parametrize(("homo", "error"), BAD_HOMOGRAPHIES)
    def test_errors(self, homo, error):
        with pytest.raises(error):
            geometry.check_homography(homo)

    def test_accepts_batched_float(self):
        geometry.check_homography(random_homographies(4).reshape(2, 2, 3, 3))
        geometry.check_homography(torch.eye(3, dtype=torch.float32))


class TestParams:
    def test_layout(self):
        params = torch.arange(1.0, 9.0, dtype=torch.float64)
        expected = torch.tensor([[2.0, 2.0, 3.0], [4.0, 6.0, 6.0], [7.0, 8.0, 1.0]], dtype=torch.float64)
        assert torch.equal(geometry.params_to_homography(params), expected)
        assert torch.equal(geometry.params_to_homography(torch.zeros(8)), torch.eye(3))

    def test_round_trip(self):
        params = 0.1 * torch.randn(2, 5, 8, dtype=torch.float64)
        homos = geometry.params_to_homography(params)
        assert homos.shape == (2, 5, 3, 3)
        torch.testing.assert_close(geometry.homography_to_params(homos), params, atol=1e-15, rtol=0)
        homos = random_homographies(6)
        round_trip = geometry.params_to_homography(geometry.homography_to_params(homos))
        torch.testing.assert_close(round_trip, homos, atol=1e-15, rtol=0)

    def test_params_ignore_the_homogeneous_scale(self):
        homos = random_homographies(3)
        torch.testing.assert_close(
            geometry.homography_to_params(-2.5 * homos),
            geometry.homography_to_params(homos),
            atol=1e-14,
            rtol=0,
        )

    @pytest.mark.parametrize(
        ("params", "error"),
        [
            ([0.0] * 8, TypeError),
            (torch.zeros(8, dtype=torch.int64), TypeError),
            (torch.zeros(2, 7), ValueError),
            (torch.zeros(()), ValueError),
        ],
    )
    def test_params_errors(self, params, error):
        with pytest.raises(error):
            geometry.params_to_homography(params)

    @pytest.mark.parametrize(("homo", "error"), BAD_HOMOGRAPHIES)
    def test_homography_errors(self, homo, error):
        with pytest.raises(error):
            geometry.homography_to_params(homo)

    def test_gradcheck(self):
        params = 0.1 * torch.randn(3, 8, dtype=torch.float64)
        assert torch.autograd.gradcheck(geometry.params_to_homography, (params.requires_grad_(),))
        homos = random_homographies(2).requires_grad_()
        assert torch.autograd.gradcheck(geometry.homography_to_params, (homos,))


class TestCorners:
    def test_corner_values(self):
        expected = torch.tensor([[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [0.0, 2.0]])
        assert torch.equal(geometry.image_corners(3, 5), expected)
        expected = torch.tensor([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
        assert torch.equal(geometry.normalized_corners(), expected)

    @pytest.mark.parametrize("normalised", [False, True])
    def test_round_trip(self, normalised):
        if normalised:
            corners = geometry.normalized_corners(dtype=torch.float64)
            offsets = 0.05 * torch.randn(4, 4, 2, dtype=torch.float64)
        else:
            corners = geometry.image_corners(HEIGHT, WIDTH, dtype=torch.float64)
            offsets = 2.0 * torch.randn(4, 4, 2, dtype=torch.float64)
        homos = geometry.corners_to_homography(offsets, corners)
        assert homos.shape == (4, 3, 3)
        # the homography moves each corner by its offset
        torch.testing.assert_close(geometry.transform_points(homos, corners), corners + offsets)
        torch.testing.assert_close(geometry.homography_to_corners(homos, corners), offsets)
        homos = random_homographies(3)
        round_trip = geometry.corners_to_homography(geometry.homography_to_corners(homos, corners), corners)
        torch.testing.assert_close(round_trip, homos)

    def test_pixel_and_normalised_corners_agree(self):
        offsets_pix = 2.0 * torch.randn(3, 4, 2, dtype=torch.float64)
        pix = geometry.corners_to_homography(
            offsets_pix, geometry.image_corners(HEIGHT, WIDTH, torch.float64)
        )
        offsets_norm = offsets_pix * torch.tensor(
            [2.0 / (WIDTH - 1), 2.0 / (HEIGHT - 1)], dtype=torch.float64
        )
        norm = geometry.corners_to_homography(offsets_norm, geometry.normalized_corners(torch.float64))
        converted = geometry.pixel_to_normalized(pix, HEIGHT, WIDTH)
        # equal up to the homogeneous scale (the conversion leaves h33 != 1 under perspective)
        torch.testing.assert_close(converted / converted[:, 2:, 2:], norm / norm[:, 2:, 2:])

    @pytest.mark.parametrize(
        ("offsets", "error"),
        [
            (torch.zeros(4, 2), ValueError),
            (torch.zeros(1, 3, 2), ValueError),
            (torch.zeros(1, 4, 3), ValueError),
            (torch.zeros(1, 4, 2, dtype=torch.int64), TypeError),
            (np.zeros((1, 4, 2)), TypeError),
        ],
    )
    def test_errors(self, offsets, error):
        with pytest.raises(error):
            geometry.corners_to_homography(offsets, geometry.normalized_corners())


class TestPixelNormalized:
    def test_matches_hand_built_normalisation(self):
        homos = random_homographies(4)
        norm = normalisation_matrix(HEIGHT, WIDTH)
        expected = norm @ homos @ torch.linalg.inv(norm)
        torch.testing.assert_close(geometry.pixel_to_normalized(homos, HEIGHT, WIDTH), expected)
        torch.testing.assert_close(geometry.normalized_to_pixel(expected, HEIGHT, WIDTH), homos)

    def test_whole_pixel_shift(self):
        shift = torch.eye(3, dtype=torch.float64)[None].clone()
        shift[0, 0, 2] = 2.0  # on a 5-wide image two pixels are half the normalised width
        out = geometry.pixel_to_normalized(shift, 4, 5)
        assert out[0, 0, 2].item() == pytest.approx(1.0, abs=1e-15)

    def test_round_trip(self):
        homos = random_homographies(5, perspective=1e-3)
        norm = geometry.pixel_to_normalized(homos, HEIGHT, WIDTH)
        torch.testing.assert_close(geometry.normalized_to_pixel(norm, HEIGHT, WIDTH), homos)

    def test_normalised_form_samples_like_opencv(self):
        image = smooth_image(HEIGHT, WIDTH)
        pix = similarity_about_centre(1.04, 2.0, 1.3, -0.8)
        pix[2, :2] = torch.tensor([1e-4, -2e-4], dtype=torch.float64)
        expected = cv2.warpPerspective(
            image, pix.numpy(), (WIDTH, HEIGHT), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
        )
        src_norm_homo_dst_norm = torch.linalg.inv(geometry.pixel_to_normalized(pix[None], HEIGHT, WIDTH))
        # grid_sample at the normalised source position of each normalised output pixel centre
        ys, xs = torch.meshgrid(
            torch.linspace(-1, 1, HEIGHT, dtype=torch.float64),
            torch.linspace(-1, 1, WIDTH, dtype=torch.float64),
            indexing="ij",
        )
        grid = geometry.transform_points(src_norm_homo_dst_norm, torch.stack([xs, ys], -1).reshape(1, -1, 2))
        tensor = torch.from_numpy(image)[None, None].double()
        sampled = F.grid_sample(tensor, grid.reshape(1, HEIGHT, WIDTH, 2), align_corners=True)[0, 0].numpy()
        via_kornia = kornia_homography_warp(
            tensor, src_norm_homo_dst_norm, (HEIGHT, WIDTH), align_corners=True
        )
        interior = np.zeros_like(expected, dtype=bool)
        interior[3:-3, 3:-3] = True
        assert np.abs(sampled - expected)[interior].max() < 1e-3
        assert np.abs(via_kornia[0, 0].numpy() - expected)[interior].max() < 1e-3
        # the wrong align_corners convention is visibly off
        wrong = F.grid_sample(tensor, grid.reshape(1, HEIGHT, WIDTH, 2), align_corners=False)[0, 0].numpy()
        assert np.abs(wrong - expected)[interior].max() > 1e-2


class TestComposeInvert:
    def test_inverse_identities(self):
        homos = random_homographies(4, perspective=1e-3)
        eye = torch.eye(3, dtype=torch.float64).expand(4, 3, 3)
        torch.testing.assert_close(geometry.compose(homos, geometry.invert(homos)), eye)
        torch.testing.assert_close(geometry.compose(geometry.invert(homos), homos), eye)
        torch.testing.assert_close(geometry.invert(geometry.invert(homos)), homos)

    def test_compose_chains_point_maps(self):
        a_homo_b, b_homo_c, c_homo_d = (
            random_homographies(3, seed=1),
            random_homographies(3, seed=2),
            random_homographies(3, seed=3),
        )
        points_c = torch.rand(3, 10, 2, dtype=torch.float64) * torch.tensor([WIDTH, HEIGHT])
        via_b = geometry.transform_points(a_homo_b, geometry.transform_points(b_homo_c, points_c))
        torch.testing.assert_close(
            geometry.transform_points(geometry.compose(a_homo_b, b_homo_c), points_c), via_b
        )
        left = geometry.compose(geometry.compose(a_homo_b, b_homo_c), c_homo_d)
        right = geometry.compose(a_homo_b, geometry.compose(b_homo_c, c_homo_d))
        torch.testing.assert_close(left, right)

    def test_compose_broadcasts(self):
        seq = random_homographies(6).reshape(2, 3, 3, 3)
        single = random_homographies(1, seed=5)[0]
        out = geometry.compose(single, seq)
        assert out.shape == (2, 3, 3, 3)
        torch.testing.assert_close(out[1, 2], single @ seq[1, 2])

    def test_transform_points_divides_by_w(self):
        homo = torch.diag(torch.tensor([2.0, 2.0, 2.0]))
        homo[2, 0] = 1.0
        out = geometry.transform_points(homo, torch.tensor([[2.0, 3.0]]))
        assert torch.equal(out, torch.tensor([[1.0, 1.5]]))  # (4, 6, 4) / 4

    @pytest.mark.parametrize(("homo", "error"), BAD_HOMOGRAPHIES)
    def test_invert_errors(self, homo, error):
        with pytest.raises(error):
            geometry.invert(homo)


class TestTranslation:
    def test_rotation_about_centre_plus_shift(self):
        homo = similarity_about_centre(1.0, 1.0, 3.0, -2.0)
        expected = torch.tensor([3.0, -2.0], dtype=torch.float64)
        torch.testing.assert_close(
            geometry.homography_to_translation(homo, HEIGHT, WIDTH), expected, atol=1e-12, rtol=0
        )

    def test_round_trip_and_layout(self):
        translation = torch.randn(2, 4, 2, dtype=torch.float64)
        homos = geometry.translation_to_homography(translation)
        assert homos.shape == (2, 4, 3, 3)
        assert torch.equal(homos[1, 2, :2, 2], translation[1, 2])
        assert torch.equal(homos[..., :2, :2], torch.eye(2, dtype=torch.float64).expand(2, 4, 2, 2))
        torch.testing.assert_close(
            geometry.homography_to_translation(homos, HEIGHT, WIDTH), translation, atol=1e-12, rtol=0
        )

    @pytest.mark.parametrize(("homo", "error"), BAD_HOMOGRAPHIES)
    def test_errors(self, homo, error):
        with pytest.raises(error):
            geometry.homography_to_translation(homo, HEIGHT, WIDTH)

    def test_translation_errors(self):
        with pytest.raises(ValueError):
            geometry.translation_to_homography(torch.zeros(3))
        with pytest.raises(TypeError):
            geometry.translation_to_homography(torch.zeros(2, dtype=torch.int32))


class TestSimilarity:
    def test_rotation_of_one_degree_about_centre_plus_shift(self):
        homo = similarity_about_centre(1.1, 1.0, 3.0, -2.0)
        expected = torch.tensor([math.log(1.1), math.radians(1.0), 3.0, -2.0], dtype=torch.float64)
        out = geometry.homography_to_similarity(homo, HEIGHT, WIDTH)
        torch.testing.assert_close(out, expected, atol=1e-12, rtol=0)
        torch.testing.assert_close(
            geometry.similarity_to_homography(expected, HEIGHT, WIDTH), homo, atol=1e-12, rtol=0
        )

    def test_matches_opencv_rotation_matrix(self):
        # OpenCV's positive angle turns counter-clockwise on screen (y down), i.e. our negative angle
        centre = ((WIDTH - 1) / 2.0, (HEIGHT - 1) / 2.0)
        expected = cv2.getRotationMatrix2D(centre, -1.0, 1.1)
        similarity = torch.tensor([math.log(1.1), math.radians(1.0), 0.0, 0.0], dtype=torch.float64)
        out = geometry.similarity_to_homography(similarity, HEIGHT, WIDTH)
        np.testing.assert_allclose(out[:2].numpy(), expected, atol=1e-12, rtol=0)

    def test_round_trip(self):
        similarity = torch.randn(3, 5, 4, dtype=torch.float64) * torch.tensor([0.2, 0.1, 5.0, 5.0])
        homos = geometry.similarity_to_homography(similarity, HEIGHT, WIDTH)
        assert homos.shape == (3, 5, 3, 3)
        torch.testing.assert_close(geometry.homography_to_similarity(homos, HEIGHT, WIDTH), similarity)

    def test_projection_of_a_shear(self):
        # closest similarity to [[1, 0.2], [0, 1]]: s cos = 1, s sin = -0.1
        homo = torch.eye(3, dtype=torch.float64)
        homo[0, 1] = 0.2
        homo[0, 2] = -0.2 * (HEIGHT - 1) / 2.0  # keep the centre in place
        out = geometry.homography_to_similarity(homo, HEIGHT, WIDTH)
        expected = torch.tensor([0.5 * math.log(1.01), math.atan2(-0.1, 1.0), 0.0, 0.0], dtype=torch.float64)
        torch.testing.assert_close(out, expected, atol=1e-12, rtol=0)

    def test_log_scales_of_inverse_zooms_cancel(self):
        zoom_in = geometry.homography_to_similarity(
            similarity_about_centre(2.0, 0.0, 0.0, 0.0), HEIGHT, WIDTH
        )
        zoom_out = geometry.homography_to_similarity(
            similarity_about_centre(0.5, 0.0, 0.0, 0.0), HEIGHT, WIDTH
        )
        assert (zoom_in[0] + zoom_out[0]).abs() < 1e-12

    @pytest.mark.parametrize(("homo", "error"), BAD_HOMOGRAPHIES)
    def test_errors(self, homo, error):
        with pytest.raises(error):
            geometry.homography_to_similarity(homo, HEIGHT, WIDTH)

    def test_similarity_errors(self):
        with pytest.raises(ValueError):
            geometry.similarity_to_homography(torch.zeros(3), HEIGHT, WIDTH)
        with pytest.raises(TypeError):
            geometry.similarity_to_homography(torch.zeros(4, dtype=torch.int64), HEIGHT, WIDTH)

    def test_gradcheck(self):
        homos = random_homographies(3, perspective=1e-3).requires_grad_()
        assert torch.autograd.gradcheck(lambda h: geometry.homography_to_similarity(h, 5, 6), (homos,))
        similarity = (0.1 * torch.randn(2, 4, dtype=torch.float64)).requires_grad_()
        assert torch.autograd.gradcheck(lambda s: geometry.similarity_to_homography(s, 5, 6), (similarity,))


class TestHomographyScale:
    def test_values(self):
        homo = torch.diag(torch.tensor([2.0, 3.0, 1.0], dtype=torch.float64))
        assert geometry.homography_scale(homo).item() == pytest.approx(math.sqrt(6.0), abs=1e-15)
        assert geometry.homography_scale(-4.0 * homo).item() == pytest.approx(math.sqrt(6.0), abs=1e-15)
        homo = similarity_about_centre(1.7, 20.0, 3.0, 4.0)
        assert geometry.homography_scale(homo).item() == pytest.approx(1.7, abs=1e-14)

    def test_same_in_pixel_and_normalised_coordinates_for_affine(self):
        homos = random_homographies(4, perspective=0.0)
        torch.testing.assert_close(
            geometry.homography_scale(geometry.pixel_to_normalized(homos, HEIGHT, WIDTH)),
            geometry.homography_scale(homos),
        )

    def test_degrees_to_radians(self):
        assert geometry.degrees_to_radians(180.0) == pytest.approx(math.pi)
