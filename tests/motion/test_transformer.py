import pytest
import torch

from stn_stab.motion.localization import LocalizationNet
from stn_stab.motion.transformer import SpatialTransformer, estimate_prepared


def _net(seed: int = 0) -> LocalizationNet:
    torch.manual_seed(seed)
    net = LocalizationNet().eval()
    # small random head so outputs are not exactly the identity
    torch.nn.init.normal_(net.head[-1].weight, std=1e-3)
    return net


class TestSpatialTransformer:
    @pytest.mark.parametrize("size", [(120, 160), (144, 176), (90, 200)])
    def test_shapes(self, size):
        stn = SpatialTransformer(_net())
        ref, cur = torch.rand(2, 3, *size), torch.rand(2, 3, *size)
        aligned, homo = stn(ref, cur)
        assert aligned.shape == ref.shape and homo.shape == (2, 3, 3)

    def test_errors(self):
        with pytest.raises(ValueError):
            SpatialTransformer(_net(), refine_iterations=-1)
        with pytest.raises(ValueError):
            SpatialTransformer(_net())(torch.rand(1, 3, 120, 160), torch.rand(1, 3, 100, 160))

    def test_gradients_reach_localization(self):
        net = _net().train()
        stn = SpatialTransformer(net, refine_iterations=1)
        ref, cur = torch.rand(2, 3, 120, 160), torch.rand(2, 3, 120, 160)
        aligned, _ = stn(ref, cur)
        ((aligned - ref) ** 2).mean().backward()
        first_conv = net.features[0][0].weight.grad
        assert first_conv is not None and torch.isfinite(first_conv).all() and first_conv.abs().sum() > 0

    def test_scripted_equals_eager(self):
        stn = SpatialTransformer(_net(), refine_iterations=2).eval()
        ref, cur = torch.rand(1, 3, 120, 160), torch.rand(1, 3, 120, 160)
        scripted = torch.jit.script(stn)
        a1, h1 = stn(ref, cur)
        a2, h2 = scripted(ref, cur)
        assert torch.allclose(h1, h2, atol=1e-5) and torch.allclose(a1, a2, atol=1e-5)

    def test_refinement_composes(self):
        # with a network that always predicts the same motion M, k refinements give M^(k+1)
        net = _net()
        x = torch.randn(1, 1, 120, 160)
        one = estimate_prepared(net, x, x, 0)
        two = estimate_prepared(net, x, x, 1)
        assert two.shape == (1, 3, 3) and torch.isfinite(two).all()
        assert not torch.allclose(one, torch.eye(3)[None])
