import math
import time

import numpy as np
import pytest
import torch

from stn_stab.data.procedural import (
    DeadLeaves,
    PhotometricAugment,
    RandomImage,
    SceneVideo,
    _shape_labels,
    clouds,
    dead_leaves,
    fractal_noise,
    photometric_augment,
    random_image,
    render_scene_video,
    textured_gradient,
)

# torch.jit.script is deprecated upstream, but the house style still requires scriptable modules
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:FutureWarning")


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def spectrum_slope(image: torch.Tensor) -> float:
    """Slope of the log-log radially averaged power spectrum of the grey image (numpy reference)."""
    grey = image.double().mean(0).numpy() if image.dim() == 3 else image.double().numpy()
    grey = grey - grey.mean()
    power = np.abs(np.fft.fft2(grey)) ** 2
    height, width = grey.shape
    freq = np.hypot(np.fft.fftfreq(height)[:, None], np.fft.fftfreq(width)[None, :])
    edges = np.logspace(np.log10(2.0 / min(height, width)), np.log10(0.3), 12)
    log_f, log_p = [], []
    for low, high in zip(edges[:-1], edges[1:], strict=True):
        band = (freq >= low) & (freq < high)
        log_f.append(np.log(freq[band].mean()))
        log_p.append(np.log(power[band].mean()))
    return float(np.polyfit(log_f, log_p, 1)[0])


def gradient_energy(images: torch.Tensor) -> float:
    dx = images[..., :, 1:] - images[..., :, :-1]
    dy = images[..., 1:, :] - images[..., :-1, :]
    return float((dx ** 2).mean() + (dy ** 2).mean())


def mean_gradient(image: torch.Tensor) -> float:
    dx = (image[..., :, 1:] - image[..., :, :-1]).abs().mean()
    dy = (image[..., 1:, :] - image[..., :-1, :]).abs().mean()
    return float(dx + dy) / 2.0


class TestFractalNoise:
    def test_shape_and_normalisation(self):
        field = fractal_noise(48, 64, gen(0), batch_size=3)
        assert field.shape == (3, 48, 64)
        assert field.dtype == torch.float32
        torch.testing.assert_close(field.mean(dim=(1, 2)), torch.zeros(3), atol=1e-5, rtol=0)
        torch.testing.assert_close(field.std(dim=(1, 2), unbiased=False), torch.ones(3), atol=1e-4, rtol=0)

    def test_deterministic_and_diverse(self):
        field = fractal_noise(32, 32, gen(1))
        torch.testing.assert_close(fractal_noise(32, 32, gen(1)), field, rtol=0, atol=0)
        assert not torch.allclose(fractal_noise(32, 32, gen(1)), fractal_noise(32, 32, gen(2)))

    @pytest.mark.parametrize("exponent", [1.0, 2.0, 3.0])
    def test_spectrum_slope(self, exponent):
        field = fractal_noise(128, 128, gen(3), batch_size=4, spectral_exponent=exponent, dtype=torch.float64)
        slopes = [spectrum_slope(f) for f in field]
        assert abs(np.mean(slopes) + exponent) < 0.25

    def test_errors(self):
        with pytest.raises(ValueError):
            fractal_noise(1, 32, gen(0))
        with pytest.raises(ValueError):
            fractal_noise(32, 32, gen(0), batch_size=0)


class TestShapeLabels:
    """The tiled rasteriser against a naive painter's algorithm written in numpy."""

    @staticmethod
    def painter(height, width, cx, cy, hx, hy, angle, is_rect):
        ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
        labels = np.zeros((height, width), dtype=np.int64)
        for i in range(len(cx)):
            dx, dy = xs - cx[i], ys - cy[i]
            along = (dx * np.cos(angle[i]) + dy * np.sin(angle[i])) / hx[i]
            across = (dy * np.cos(angle[i]) - dx * np.sin(angle[i])) / hy[i]
            if is_rect[i]:
                inside = np.maximum(np.abs(along), np.abs(across)) <= 1.0
            else:
                inside = along ** 2 + across ** 2 <= 1.0
            labels[inside] = i + 1
        return labels

    def test_matches_painter(self):
        g = gen(4)
        n, height, width = 60, 37, 53  # sizes that are not multiples of the tile
        cx = torch.rand(n, generator=g, dtype=torch.float64) * 70 - 8
        cy = torch.rand(n, generator=g, dtype=torch.float64) * 50 - 6
        hx = torch.rand(n, generator=g, dtype=torch.float64) * 12 + 0.7
        hy = torch.rand(n, generator=g, dtype=torch.float64) * 6 + 0.7
        angle = torch.rand(n, generator=g, dtype=torch.float64) * math.pi
        is_rect = torch.rand(n, generator=g) < 0.5
        labels = _shape_labels(height, width, cx, cy, hx, hy, angle, is_rect)
        expected = self.painter(height, width, cx.numpy(), cy.numpy(), hx.numpy(), hy.numpy(), angle.numpy(),
                                is_rect.numpy())
        assert labels.shape == (height, width)
        assert (labels.numpy() != expected).mean() < 1e-3  # only ties exactly on an edge may differ
        assert len(np.unique(expected)) > 20

    def test_offscreen_shapes_draw_nothing(self):
        one = torch.ones(2, dtype=torch.float64)
        labels = _shape_labels(16, 16, torch.tensor([-50.0, 100.0], dtype=torch.float64), 8 * one, 3 * one,
                               3 * one, 0 * one, torch.tensor([True, False]))
        assert int(labels.abs().sum()) == 0


class TestDeadLeaves:
    def test_shape_range_dtype(self):
        image = dead_leaves(60, 80, gen(0))
        assert image.shape == (3, 60, 80)
        assert image.dtype == torch.float32
        assert float(image.min()) >= 0.0 and float(image.max()) <= 1.0
        assert dead_leaves(20, 24, gen(0), dtype=torch.float64).dtype == torch.float64

    def test_deterministic_and_diverse(self):
        torch.testing.assert_close(dead_leaves(48, 64, gen(5)), dead_leaves(48, 64, gen(5)), rtol=0, atol=0)
        assert (dead_leaves(48, 64, gen(5)) - dead_leaves(48, 64, gen(6))).abs().mean() > 0.05

    def test_textured_and_natural_spectrum(self):
        slopes, gradients = [], []
        for seed in range(4):
            image = dead_leaves(120, 160, gen(seed))
            slopes.append(spectrum_slope(image))
            gradients.append(mean_gradient(image))
        assert all(-3.0 < s < -1.0 for s in slopes), slopes
        assert min(gradients) > 0.01, gradients

    def test_surfaces_are_not_flat(self):
        flat = dead_leaves(96, 128, gen(7), texture_strength=0.0, antialias=False)
        textured = dead_leaves(96, 128, gen(7), texture_strength=0.3, antialias=False)
        # the same shapes and colours: only the texture inside them differs
        assert mean_gradient(textured) > 2.0 * mean_gradient(flat)

    def test_shape_count_controls_structure(self):
        few = dead_leaves(64, 64, gen(8), n_shapes=1, texture_strength=0.0, antialias=False)
        many = dead_leaves(64, 64, gen(8), n_shapes=800, texture_strength=0.0, antialias=False)
        count = lambda image: len(torch.unique(image.reshape(3, -1), dim=1).T)  # noqa: E731
        assert count(few) <= 2 < 50 < count(many)

    def test_module_matches_function_and_script(self):
        module = DeadLeaves(n_shapes=200, texture_strength=0.1)
        expected = dead_leaves(32, 40, gen(9), n_shapes=200, texture_strength=0.1)
        torch.testing.assert_close(module(32, 40, gen(9)), expected, rtol=0, atol=0)
        torch.testing.assert_close(torch.jit.script(module)(32, 40, gen(9)), expected, rtol=0, atol=0)

    def test_errors(self):
        with pytest.raises(ValueError):
            dead_leaves(1, 10, gen(0))
        with pytest.raises(ValueError):
            dead_leaves(10, 10, gen(0), min_radius_frac=0.5, max_radius_frac=0.1)
        with pytest.raises(ValueError):
            dead_leaves(10, 10, gen(0), rect_prob=0.8, line_prob=0.5)
        with pytest.raises(ValueError):
            dead_leaves(10, 10, gen(0), n_shapes=0)
        with pytest.raises(ValueError):
            dead_leaves(10, 10, gen(0), texture_strength=-1.0)

    @pytest.mark.slow
    def test_speed_240x320(self):
        # against rasterising every shape on the whole image, timed here: a fixed budget in seconds failed on a
        # VM three times slower than the one it was set on (28 ms against 20), though the tiling paid as before
        torch.set_num_threads(1)

        def whole_image_discs(n_shapes: int, height: int, width: int) -> torch.Tensor:
            ys = torch.arange(height, dtype=torch.float32)[:, None]
            xs = torch.arange(width, dtype=torch.float32)[None, :]
            params = torch.rand(n_shapes, 4, generator=gen(0))
            image = torch.zeros(3, height, width)
            for cx, cy, radius, grey in params.tolist():
                inside = (xs - cx * width) ** 2 + (ys - cy * height) ** 2 < (radius * 60.0) ** 2
                image[:, inside] = grey
            return image

        def best_cpu_time(make, runs: int) -> float:
            make(0)
            cpu = []
            for seed in range(runs):
                start = time.process_time()
                make(seed)
                cpu.append(time.process_time() - start)
            # the best run: the machine may be shared, and contention only ever adds time
            return min(cpu)

        tiled = best_cpu_time(lambda seed: dead_leaves(240, 320, gen(seed), n_shapes=600), 10)
        whole = best_cpu_time(lambda seed: whole_image_discs(600, 240, 320), 3)
        # measured 0.030 against 0.223 s (7.4x) on a 2-core AMD EPYC VM
        assert tiled < whole / 3.0


class TestCloudsAndGradient:
    @pytest.mark.parametrize("make", [clouds, textured_gradient])
    def test_shape_range_determinism(self, make):
        image = make(40, 56, gen(0))
        assert image.shape == (3, 40, 56)
        assert float(image.min()) >= 0.0 and float(image.max()) <= 1.0
        torch.testing.assert_close(make(40, 56, gen(0)), image, rtol=0, atol=0)
        assert not torch.allclose(make(40, 56, gen(1)), image)
        assert mean_gradient(image) > 1e-3

    def test_clouds_spectrum(self):
        slopes = [spectrum_slope(clouds(128, 128, gen(s))) for s in range(4)]
        assert all(-3.6 < s < -1.8 for s in slopes), slopes


class TestRandomImage:
    def test_shape_range_determinism_diversity(self):
        images = [random_image(40, 48, gen(s)) for s in range(6)]
        for image in images:
            assert image.shape == (3, 40, 48)
            assert float(image.min()) >= 0.0 and float(image.max()) <= 1.0
        torch.testing.assert_close(random_image(40, 48, gen(3)), images[3], rtol=0, atol=0)
        assert min((a - b).abs().mean() for a, b in zip(images[:-1], images[1:], strict=True)) > 0.01

    def test_single_kind(self):
        # with only the dead-leaves kind and no effects, the image is a dead-leaves image (same statistics)
        image = random_image(120, 160, gen(1), clouds_weight=0.0, gradient_weight=0.0, augment_prob=0.0)
        assert -3.0 < spectrum_slope(image) < -1.0

    def test_module_matches_function_and_script(self):
        module = RandomImage(augment_prob=0.5)
        expected = random_image(24, 32, gen(2), augment_prob=0.5)
        torch.testing.assert_close(module(24, 32, gen(2)), expected, rtol=0, atol=0)
        torch.testing.assert_close(torch.jit.script(module)(24, 32, gen(2)), expected, rtol=0, atol=0)

    def test_errors(self):
        with pytest.raises(ValueError):
            random_image(16, 16, gen(0), dead_leaves_weight=0.0, clouds_weight=0.0, gradient_weight=0.0)
        with pytest.raises(ValueError):
            random_image(16, 16, gen(0), clouds_weight=-1.0)
        with pytest.raises(ValueError):
            random_image(16, 16, gen(0), augment_prob=1.5)


ONLY = {name: 0.0 for name in ["p_color", "p_low_contrast", "p_dark", "p_low_texture", "p_blur", "p_noise"]}


def only(name: str) -> dict:
    return {**ONLY, name: 1.0}


@pytest.fixture(scope="module")
def scenes() -> torch.Tensor:
    return torch.stack([dead_leaves(48, 64, gen(s)) for s in range(4)])


class TestPhotometricAugment:
    @pytest.mark.parametrize("shape", [(3, 16, 20), (4, 3, 16, 20), (2, 3, 3, 16, 20)])
    def test_shapes_and_range(self, shape):
        images = torch.rand(shape, generator=gen(0))
        out = photometric_augment(images, gen(1), 1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
        assert out.shape == images.shape
        assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0

    def test_no_effect_is_identity(self, scenes):
        torch.testing.assert_close(photometric_augment(scenes, gen(0), **ONLY), scenes, rtol=0, atol=0)

    def test_deterministic(self, scenes):
        a = photometric_augment(scenes, gen(3), 0.5, 0.5, 0.5, 0.5, 0.5, 0.5)
        torch.testing.assert_close(photometric_augment(scenes, gen(3), 0.5, 0.5, 0.5, 0.5, 0.5, 0.5), a,
                                   rtol=0, atol=0)

    def test_dark(self, scenes):
        out = photometric_augment(scenes, gen(0), **only("p_dark"))
        assert (out.mean(dim=(1, 2, 3)) < 0.6 * scenes.mean(dim=(1, 2, 3))).all()

    def test_low_contrast(self, scenes):
        out = photometric_augment(scenes, gen(0), **only("p_low_contrast"))
        ratio = out.std(dim=(1, 2, 3)) / scenes.std(dim=(1, 2, 3))
        assert (ratio > 0.15).all() and (ratio < 0.55).all()
        torch.testing.assert_close(out.mean(dim=(1, 2, 3)), scenes.mean(dim=(1, 2, 3)), atol=1e-3, rtol=0)

    @pytest.mark.parametrize("effect", ["p_blur", "p_low_texture"])
    def test_blur_and_low_texture_reduce_gradients(self, scenes, effect):
        out = photometric_augment(scenes, gen(0), **only(effect))
        for before, after in zip(scenes, out, strict=True):
            assert gradient_energy(after) < 0.8 * gradient_energy(before)

    def test_blur_matches_kornia(self, scenes):
        from kornia.filters import gaussian_blur2d

        out = photometric_augment(scenes[:1], gen(0), **only("p_blur"))
        # recover the sigma that was drawn (same stream) and blur with kornia directly
        sigmas = np.linspace(0.5, 2.5, 201)
        errors = [(gaussian_blur2d(scenes[:1], (2 * math.ceil(3 * s) + 1,) * 2, (s, s)) - out).abs().max()
                  for s in sigmas]
        assert float(min(errors)) < 2e-3

    def test_noise(self, scenes):
        out = photometric_augment(scenes, gen(0), **only("p_noise"))
        residual = (out - scenes).std(dim=(1, 2, 3))
        assert (residual > 0.003).all() and (residual < 0.06).all()

    def test_colour_changes_colour_keeps_structure(self, scenes):
        out = photometric_augment(scenes, gen(0), **only("p_color"))
        assert (out - scenes).abs().mean() > 0.005
        grey = torch.full((1, 3, 8, 8), 0.5)
        grey_out = photometric_augment(grey, gen(0), **only("p_color"))
        # a hue rotation and a saturation change keep grey grey; only the white balance tints it
        assert float(grey_out.std(dim=1).max()) < 0.1

    def test_group_shares_the_change(self, scenes):
        pair = torch.stack([scenes[0], scenes[0]])[None]  # (1, 2, 3, H, W): one group of two equal images
        effects = {**ONLY, "p_color": 1.0, "p_low_contrast": 1.0, "p_blur": 1.0, "p_low_texture": 1.0}
        out = photometric_augment(pair, gen(5), **effects)
        torch.testing.assert_close(out[0, 0], out[0, 1], rtol=0, atol=0)
        assert (out[0, 0] - scenes[0]).abs().mean() > 0.01
        noisy = photometric_augment(pair, gen(5), **{**effects, "p_noise": 1.0})
        difference = (noisy[0, 0] - noisy[0, 1]).std()
        assert 0.003 < float(difference) < 0.08  # the noise is independent per image, the rest shared

    def test_independent_images_differ(self):
        images = dead_leaves(32, 32, gen(0))[None].repeat(6, 1, 1, 1)
        out = photometric_augment(images, gen(1), **only("p_low_contrast"))
        assert len(torch.unique(out.std(dim=(1, 2, 3)))) == 6

    def test_gradcheck(self):
        images = 0.35 + 0.25 * torch.rand(1, 3, 6, 7, generator=gen(0), dtype=torch.float64)
        images.requires_grad_()
        effects = {**ONLY, "p_low_contrast": 1.0, "p_dark": 1.0, "p_blur": 1.0}
        assert torch.autograd.gradcheck(lambda x: photometric_augment(x, gen(3), **effects), (images,))

    def test_module_matches_function_and_script(self, scenes):
        module = PhotometricAugment(0.5, 0.5, 0.5, 0.5, 0.5, 0.5)
        groups = scenes.view(2, 2, 3, 48, 64)
        expected = photometric_augment(groups, gen(7), 0.5, 0.5, 0.5, 0.5, 0.5, 0.5)
        torch.testing.assert_close(module(groups, gen(7)), expected, rtol=0, atol=0)
        torch.testing.assert_close(torch.jit.script(module)(groups, gen(7)), expected, rtol=0, atol=0)

    def test_errors(self):
        with pytest.raises(TypeError):
            photometric_augment(torch.zeros(3, 8, 8, dtype=torch.uint8), gen(0))
        with pytest.raises(TypeError):
            photometric_augment(np.zeros((3, 8, 8)), gen(0))
        with pytest.raises(ValueError):
            photometric_augment(torch.zeros(4, 8, 8), gen(0))
        with pytest.raises(ValueError):
            photometric_augment(torch.zeros(8, 8), gen(0))
        with pytest.raises(ValueError):
            photometric_augment(torch.zeros(3, 8, 8), gen(0), p_blur=2.0)


class TestRenderSceneVideo:
    def test_shape_range_determinism(self):
        video = render_scene_video(5, 36, 48, gen(0))
        assert video.shape == (5, 3, 36, 48)
        assert float(video.min()) >= 0.0 and float(video.max()) <= 1.0
        torch.testing.assert_close(render_scene_video(5, 36, 48, gen(0)), video, rtol=0, atol=0)
        assert not torch.allclose(render_scene_video(5, 36, 48, gen(1)), video)

    def test_textured_everywhere(self):
        video = render_scene_video(3, 64, 80, gen(2))
        blocks = video.unfold(2, 16, 16).unfold(3, 16, 16)  # (T, 3, 4, 5, 16, 16)
        block_std = blocks.std(dim=(-1, -2)).mean(dim=1)
        assert float(block_std.min()) > 0.005

    def test_pan_moves_the_scene(self):
        # an integer pan and no zoom nor objects: frame t+1 is frame t shifted left by one pixel
        video = render_scene_video(4, 30, 40, gen(3), pan_px_per_frame=(1.0, 0.0), zoom_amplitude=0.0,
                                   num_objects=0)
        torch.testing.assert_close(video[1:, :, :, :-1], video[:-1, :, :, 1:], atol=1e-4, rtol=0)
        assert (video[1:] - video[:-1]).abs().mean() > 0.01

    def test_long_pan_stays_on_the_canvas(self):
        # the canvas grows with the path: no border-replicated stripes even after a long pan
        video = render_scene_video(60, 24, 32, gen(4), pan_px_per_frame=(2.0, 1.0), num_objects=0)
        last = video[-1]
        assert float(last[:, :, -3:].std()) > 0.005 and float(last[:, -3:, :].std()) > 0.005

    def test_objects_move_on_their_own(self):
        kwargs = {"pan_px_per_frame": (0.0, 0.0), "zoom_amplitude": 0.0}
        still = render_scene_video(6, 40, 50, gen(5), num_objects=0, **kwargs)
        assert float((still[1:] - still[:-1]).abs().max()) < 1e-5
        moving = render_scene_video(6, 40, 50, gen(5), num_objects=2, **kwargs)
        assert float((moving[1:] - moving[:-1]).abs().mean()) > 1e-3

    def test_module_matches_function_and_script(self):
        module = SceneVideo(pan_px_per_frame=(0.3, -0.2), num_objects=1)
        expected = render_scene_video(3, 24, 32, gen(6), pan_px_per_frame=(0.3, -0.2), num_objects=1)
        torch.testing.assert_close(module(3, 24, 32, gen(6)), expected, rtol=0, atol=0)
        torch.testing.assert_close(torch.jit.script(module)(3, 24, 32, gen(6)), expected, rtol=0, atol=0)

    def test_errors(self):
        with pytest.raises(ValueError):
            render_scene_video(0, 16, 16, gen(0))
        with pytest.raises(ValueError):
            render_scene_video(2, 16, 16, gen(0), canvas_scale=0.5)
        with pytest.raises(ValueError):
            render_scene_video(2, 16, 16, gen(0), num_objects=-1)
        with pytest.raises(ValueError):
            render_scene_video(2, 16, 16, gen(0), zoom_period_frames=0.0)


@pytest.mark.parametrize("make", [lambda g: fractal_noise(8, 8, g), lambda g: dead_leaves(8, 8, g),
                                  lambda g: random_image(8, 8, g), lambda g: render_scene_video(1, 8, 8, g)])
def test_generator_type_is_checked(make):
    with pytest.raises(TypeError, match="torch.Generator"):
        make(0)
