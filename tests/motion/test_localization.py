import pytest
import torch

from stn_stab.geometry import normalized_corners
from stn_stab.motion.localization import (
    NET_HEIGHT,
    NET_WIDTH,
    LocalizationNet,
    _norm_to_net_pixels,
    center_crop_box,
    crop_normalized_to_frame_pixels,
    homography_to_raw,
    prepare_frames,
    raw_to_homography,
)


def _random_homo_norm(batch: int, scale: float = 0.05, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    src = normalized_corners().expand(batch, 4, 2)
    from stn_stab.motion.localization import _perspective_from_corners

    return _perspective_from_corners(src, src + scale * torch.randn(batch, 4, 2, generator=g))


class TestPrepareFrames:
    @pytest.mark.parametrize("size", [(120, 160), (240, 320), (272, 640), (144, 176), (480, 360)])
    def test_shape_any_size(self, size):
        out = prepare_frames(torch.rand(2, 3, *size))
        assert out.shape == (2, 1, NET_HEIGHT, NET_WIDTH)
        assert torch.allclose(out.mean(dim=(2, 3)), torch.zeros(2, 1), atol=1e-4)

    def test_grey_input(self):
        assert prepare_frames(torch.rand(1, 1, 60, 80)).shape == (1, 1, 120, 160)

    def test_errors(self):
        with pytest.raises(ValueError):
            prepare_frames(torch.rand(3, 120, 160))
        with pytest.raises(ValueError):
            prepare_frames(torch.rand(1, 2, 120, 160))

    def test_crop_box_aspect(self):
        top, left, h, w = center_crop_box(272, 640)
        assert (h, w) == (272, 363) and left == (640 - 363) // 2 and top == 0


class TestParameterizations:
    @pytest.mark.parametrize("param", ["corners", "matrix"])
    def test_round_trip(self, param):
        homo = _random_homo_norm(5)
        raw = homography_to_raw(homo, param, 0.1)
        assert raw.shape == (5, 8)
        assert torch.allclose(raw_to_homography(raw, param, 0.1), homo / homo[:, 2:3, 2:3], atol=1e-5)

    def test_zero_is_identity(self):
        for param in ("corners", "matrix"):
            assert torch.allclose(raw_to_homography(torch.zeros(2, 8), param, 0.1), torch.eye(3).expand(2, 3, 3),
                                  atol=1e-6)

    def test_bad_parameterization(self):
        with pytest.raises(ValueError):
            LocalizationNet(parameterization="euler")


class TestLocalizationNet:
    @pytest.mark.parametrize("size", [(120, 160), (90, 200), (240, 320)])
    def test_shapes(self, size):
        net = LocalizationNet().eval()
        out = net(torch.rand(2, 3, *size), torch.rand(2, 3, *size))
        assert out.shape == (2, 8)
        assert net.to_homography(out).shape == (2, 3, 3)

    def test_starts_at_identity(self):
        net = LocalizationNet().eval()
        homo = net.to_homography(net(torch.rand(1, 3, 120, 160), torch.rand(1, 3, 120, 160)))
        assert torch.allclose(homo, torch.eye(3)[None], atol=1e-6)

    def test_mismatched_inputs(self):
        with pytest.raises(ValueError):
            LocalizationNet()(torch.rand(1, 3, 120, 160), torch.rand(1, 3, 60, 80))

    def test_scripted_equals_eager(self):
        torch.manual_seed(0)
        net = LocalizationNet().eval()
        for p in net.head[-1].parameters():
            torch.nn.init.normal_(p, std=0.01)
        ref, cur = torch.rand(2, 3, 130, 170), torch.rand(2, 3, 130, 170)
        scripted = torch.jit.script(net)
        assert torch.allclose(scripted(ref, cur), net(ref, cur), atol=1e-5)
        assert torch.allclose(scripted.to_homography(scripted(ref, cur)), net.to_homography(net(ref, cur)),
                              atol=1e-5)


class TestCropToPixels:
    def test_identity_stays_identity(self):
        eye = torch.eye(3)[None]
        assert torch.allclose(crop_normalized_to_frame_pixels(eye, 272, 640), eye, atol=1e-4)

    def test_translation_scales_with_resolution(self):
        # a shift of 0.1 normalised units in the 160-wide network image is 0.1 * 159 / 2 net pixels
        homo = torch.eye(3)[None].clone()
        homo[0, 0, 2] = 0.1
        net_px = _norm_to_net_pixels(homo)[0, 0, 2]
        full = crop_normalized_to_frame_pixels(homo, 480, 640)[0, 0, 2]
        assert torch.isclose(net_px, torch.tensor(0.1 * 159 / 2), atol=1e-5)
        assert torch.isclose(full, net_px * 4, atol=1e-4)


class TestFoldBatchNorms:
    @staticmethod
    def trained_like(seed: int = 0) -> LocalizationNet:
        # random weights and BatchNorm statistics, so that folding has something to fold
        torch.manual_seed(seed)
        net = LocalizationNet()
        for module in net.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.uniform_(-0.5, 0.5)
                module.running_var.uniform_(0.5, 2.0)
                module.weight.data.uniform_(0.5, 1.5)
                module.bias.data.uniform_(-0.2, 0.2)
        torch.nn.init.normal_(net.head[-1].weight, std=0.01)
        return net.eval()

    def inputs(self):
        g = torch.Generator().manual_seed(1)
        return prepare_frames(torch.rand(4, 1, 120, 160, generator=g)), prepare_frames(
            torch.rand(4, 1, 120, 160, generator=g))

    def test_same_outputs_without_batch_norms(self):
        from stn_stab.motion.localization import fold_batch_norms

        net = self.trained_like()
        folded = fold_batch_norms(net)
        assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
        ref, cur = self.inputs()
        with torch.no_grad():
            expected, got = net.forward_prepared(ref, cur), folded.forward_prepared(ref, cur)
        assert expected.abs().max() > 1e-3  # not a trivially zero output
        torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-5)

    def test_inplace_folds_the_net_itself(self):
        from stn_stab.motion.localization import fold_batch_norms

        net, reference = self.trained_like(), self.trained_like()
        assert fold_batch_norms(net, inplace=True) is net
        assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())
        ref, cur = self.inputs()
        with torch.no_grad():
            torch.testing.assert_close(net.forward_prepared(ref, cur), reference.forward_prepared(ref, cur),
                                       rtol=1e-4, atol=1e-5)

    def test_copy_leaves_the_net_alone(self):
        from stn_stab.motion.localization import fold_batch_norms

        net = self.trained_like()
        assert fold_batch_norms(net) is not net
        assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules()) == 8

    def test_the_shipped_weights(self):
        from stn_stab.motion.checkpoint import load_localization
        from stn_stab.motion.localization import fold_batch_norms

        net = load_localization()
        ref, cur = self.inputs()
        with torch.no_grad():
            torch.testing.assert_close(fold_batch_norms(net).estimate(ref, cur), net.estimate(ref, cur),
                                       rtol=1e-4, atol=1e-5)

    def test_the_original_is_unchanged_and_its_mode_too(self):
        from stn_stab.motion.localization import fold_batch_norms

        net = self.trained_like().train()
        before = {k: v.clone() for k, v in net.state_dict().items()}
        folded = fold_batch_norms(net)
        assert net.training and not folded.training
        assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())
        assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules()) == 8

    def test_scripted_equals_eager(self):
        from stn_stab.motion.localization import fold_batch_norms

        folded = fold_batch_norms(self.trained_like())
        ref, cur = self.inputs()
        with torch.no_grad():
            torch.testing.assert_close(torch.jit.script(folded).estimate(ref, cur), folded.estimate(ref, cur))

    def test_errors(self):
        from stn_stab.motion.localization import fold_batch_norms

        with pytest.raises(TypeError, match="LocalizationNet"):
            fold_batch_norms(torch.nn.Conv2d(2, 2, 3))
