import warnings
from typing import List

import pytest
import torch
from torch import nn
from torchmetrics.functional.image import structural_similarity_index_measure as ssim

from stn_stab.motion.estimator import MotionEstimator
from stn_stab.motion.localization import LocalizationNet
from stn_stab.planning import LagAveragePlanner, PathSmoothingPlanner, chain_lags
from stn_stab.smoothing import EWMA
from stn_stab.stabilizer import StabilizerModule, crop_offset, describe
from stn_stab.synthesis import crop_size, homography_warp
from stn_stab.systems import DEFAULT_METHOD, build_stabilizer

T, H, W = 5, 48, 64


def tiny_estimator(seed: int = 0) -> MotionEstimator:
    """A random localisation net whose head gives small, non-zero motion (no weights file).

    It has the shipped network's layer sizes: TorchScript binds ``estimate_prepared(net: LocalizationNet)``
    to the first LocalizationNet layout it compiles in a process, so scripting nets of two layouts in one
    pytest run fails (a limitation of stn_stab.motion, reported); one layout everywhere avoids it.
    """
    torch.manual_seed(seed)
    net = LocalizationNet(widths=[16, 32, 64, 96], hidden=256).eval()
    nn.init.normal_(net.head[-1].weight, std=1e-3)
    return MotionEstimator(net, batch_size=8, lk_iterations=1, lk_coarse_iterations=1)


def tiny_module(synthesis: str = "warp", crop_ratio: float = 0.1, train_estimator: bool = False) -> StabilizerModule:
    return StabilizerModule(tiny_estimator(), PathSmoothingPlanner(EWMA(0.3), "similarity"), synthesis, crop_ratio,
                            train_estimator=train_estimator)


def video(frames: int = T, seed: int = 0) -> torch.Tensor:
    return torch.rand(frames, 3, H, W, generator=torch.Generator().manual_seed(seed))


def script(module: nn.Module) -> torch.jit.ScriptModule:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        return torch.jit.script(module)


class TestStabilizerModule:
    def test_shapes(self):
        module = tiny_module()
        out = module(video())
        assert out.shape == (T, 3, 44, 58) and out.dtype == torch.float32
        assert (out.shape[-2], out.shape[-1]) == module.output_size(H, W)
        batched = module(torch.stack([video(seed=1), video(seed=2)]))
        assert batched.shape == (2, T, 3, 44, 58)
        torch.testing.assert_close(batched[1], module(video(seed=2)))

    @pytest.mark.parametrize("crop_ratio", [0.0, 0.1, 0.25])
    def test_crop_ratio(self, crop_ratio):
        module = tiny_module(crop_ratio=crop_ratio)
        out = module(video(3))
        assert (out.shape[-2], out.shape[-1]) == crop_size(H, W, crop_ratio, True)
        assert out.shape[-2] % 2 == 0 and out.shape[-1] % 2 == 0
        odd = module(torch.rand(3, 3, 49, 67))
        assert odd.shape[-2] % 2 == 0 and odd.shape[-1] % 2 == 0

    def test_errors(self):
        module = tiny_module()
        with pytest.raises(TypeError, match="float"):
            module((video() * 255).to(torch.uint8))
        with pytest.raises(ValueError, match="shape|T, C, H, W"):
            module(video()[0])
        with pytest.raises(ValueError, match="T, C, H, W"):
            module(video()[None, None])
        with pytest.raises(ValueError, match="synthesis"):
            StabilizerModule(tiny_estimator(), LagAveragePlanner(3), "nearest")
        for ratio in (-0.1, 1.0, 1.5, float("nan")):
            with pytest.raises(ValueError, match="crop_ratio"):
                StabilizerModule(tiny_estimator(), LagAveragePlanner(3), "warp", ratio)

    def test_stages_compose_to_forward(self):
        module = tiny_module()
        frames = video()
        past_homo_cur, valid = module.estimate(frames)
        assert past_homo_cur.shape == (T, 1, 3, 3) and valid.shape == (T, 1)
        corrections = module.plan(past_homo_cur, valid, H, W)
        assert corrections.shape == (T, 3, 3)
        # the random net moves the frames: the test below is not about identities
        assert (corrections - torch.eye(3)).abs().max() > 1e-3
        torch.testing.assert_close(module.render(frames, corrections), module(frames))

    def test_warp_render_equals_warp_then_crop(self):
        module = tiny_module()
        frames = video()
        corrections = module.plan(*module.estimate(frames), H, W)
        top, left, out_h, out_w = crop_offset(H, W, 0.1)
        full = homography_warp(frames, corrections)
        # float32 grids differ in the last bits once offset by the crop: 1e-5 on noise frames
        torch.testing.assert_close(module.render(frames, corrections), full[..., top:top + out_h, left:left + out_w],
                                   atol=1e-4, rtol=0.0)

    def test_translate_copies_input_pixels(self):
        module = tiny_module("translate")
        frames = video(2)
        corrections = torch.eye(3).repeat(2, 1, 1)
        corrections[0, :2, 2] = torch.tensor([3.2, -2.0])          # rounds to (3, -2)
        corrections[1, :2, 2] = torch.tensor([-1.0, 2.0])
        out = module.render(frames, corrections)
        top, left, out_h, out_w = crop_offset(H, W, 0.1)
        assert (top, left) == (2, 3)
        for t, (dx, dy) in enumerate([(3, -2), (-1, 2)]):
            expected = frames[t, :, top - dy:top - dy + out_h, left - dx:left - dx + out_w]
            assert torch.equal(out[t], expected)
        # through forward too: every output pixel is an input pixel of its frame, or a zero border
        out = module(frames)
        for t in range(2):
            values = set(frames[t].flatten().tolist()) | {0.0}
            assert set(out[t].flatten().tolist()) <= values

    def test_end_to_end_gradient(self):
        module = build_stabilizer("similarity-filter", estimator=tiny_estimator(), fps=30, train_estimator=True)
        module.train()
        frames = video()
        target = torch.rand(T, 3, *module.output_size(H, W), generator=torch.Generator().manual_seed(5))
        loss = 1.0 - ssim(module(frames), target, data_range=1.0)
        loss.backward()
        grad = module.estimator.localization.features[0][0].weight.grad
        assert grad is not None and bool(torch.isfinite(grad).all()) and float(grad.abs().sum()) > 0.0
        head = module.estimator.localization.head[-1].weight.grad
        assert head is not None and float(head.abs().sum()) > 0.0

    def test_in_sequential(self):
        conv = nn.Conv2d(3, 4, 3, padding=1)
        model = nn.Sequential(tiny_module(train_estimator=True), conv)
        out = model(video(3))
        assert out.shape == (3, 4, 44, 58)
        out.square().mean().backward()
        assert conv.weight.grad is not None
        assert float(model[0].estimator.localization.features[0][0].weight.grad.abs().sum()) > 0.0

    @pytest.mark.parametrize("device", ["cpu", "cuda"])
    def test_device_follows_input(self, device):
        if device == "cuda" and not torch.cuda.is_available():
            pytest.skip("no CUDA device")
        module = tiny_module().to(device)
        out = module(video(3).to(device))
        assert out.device.type == device
        cpu = tiny_module()(video(3))
        torch.testing.assert_close(out.cpu(), cpu, atol=1e-4, rtol=0.0)

    def test_float64(self):
        module = tiny_module().double()
        out = module(video(3).double())
        assert out.dtype == torch.float64

    @pytest.mark.parametrize("method", [DEFAULT_METHOD, "translation-filter", "homography-ma"])
    def test_scripted_equals_eager(self, method):
        window = {"window": 3} if method == "homography-ma" else {}
        module = build_stabilizer(method, estimator=tiny_estimator(), fps=30, **window).eval()
        frames = video()
        eager = module(frames)
        scripted = script(module)
        # without the profiling executor's optimisation runs: same semantics, 10x faster on first calls
        with torch.jit.optimized_execution(False):
            torch.testing.assert_close(scripted(frames), eager, atol=1e-5, rtol=0.0)
            torch.testing.assert_close(scripted(frames[None])[0], eager, atol=1e-5, rtol=0.0)

    def test_chained_lag_motion(self):
        planner = LagAveragePlanner(4, "mean", False, "homography")
        direct = StabilizerModule(tiny_estimator(), planner, "warp", lag_motion="direct")
        chained = StabilizerModule(tiny_estimator(), planner, "warp", lag_motion="chained")
        assert direct.lags() == [1, 2, 3, 4] and chained.lags() == [1]
        frames = video(8)
        lag_one, valid = chained.estimate(frames)
        assert lag_one.shape == (8, 1, 3, 3) and valid.shape == (8, 1)
        # the plan from the lag-1 motion equals the direct plan given the composed lags
        composed, composed_valid = chain_lags(lag_one[:, 0], [1, 2, 3, 4])
        torch.testing.assert_close(chained.plan(lag_one, valid, H, W), direct.plan(composed, composed_valid, H, W))
        assert chained(frames).shape == direct(frames).shape
        with pytest.raises(ValueError, match="lag_motion"):
            StabilizerModule(tiny_estimator(), planner, "warp", lag_motion="both")

    def test_chained_scripted_equals_eager(self):
        module = build_stabilizer("translation-ewma", estimator=tiny_estimator(), window=3,
                                  lag_motion="chained").eval()
        frames = video()
        with torch.jit.optimized_execution(False):
            torch.testing.assert_close(script(module)(frames), module(frames), atol=1e-5, rtol=0.0)

    def test_describe(self):
        text = describe(tiny_module())
        assert text.startswith("PathSmoothingPlanner(") and "warp" in text and "crop 0.1" in text
        # the path filter and its settings are named (the CLI's summary line)
        assert "EWMA(" in text and "model=similarity" in text and "still_camera=off" in text


def _bn_stats(module: nn.Module) -> List[torch.Tensor]:
    return [t.clone() for m in module.modules() if isinstance(m, nn.BatchNorm2d)
            for t in (m.running_mean, m.running_var)]


class Wrapper(nn.Module):
    """A user's training model holding the stabiliser in front of its own layers."""

    def __init__(self, stabilizer: StabilizerModule) -> None:
        super().__init__()
        self.stabilizer = stabilizer
        self.conv = nn.Conv2d(3, 4, 3, padding=1)
        self.bn = nn.BatchNorm2d(4)

    def forward(self, video: torch.Tensor) -> torch.Tensor:
        return self.bn(self.conv(self.stabilizer(video)))


class TestTrainMode:
    def test_estimator_frozen_and_in_eval_by_default(self):
        model = Wrapper(tiny_module())
        frames = video()
        eval_motion = model.stabilizer.estimate(frames)[0]
        eval_out = model.stabilizer(frames)
        before = _bn_stats(model.stabilizer.estimator)
        model.train()
        assert model.training and model.stabilizer.training and model.bn.training
        assert not model.stabilizer.estimator.training
        assert not any(m.training for m in model.stabilizer.estimator.modules())
        assert not any(p.requires_grad for p in model.stabilizer.estimator.parameters())
        torch.testing.assert_close(model.stabilizer.estimate(frames)[0], eval_motion, atol=0.0, rtol=0.0)
        out = model(frames)
        torch.testing.assert_close(model.stabilizer(frames), eval_out, atol=0.0, rtol=0.0)
        for new, old in zip(_bn_stats(model.stabilizer.estimator), before, strict=True):
            assert torch.equal(new, old)
        # the user's own layers train, and gradients still reach the input through the frozen estimator
        frames = frames.clone().requires_grad_(True)
        model(frames).square().mean().backward()
        assert model.conv.weight.grad is not None and frames.grad is not None
        assert float(frames.grad.abs().sum()) > 0.0
        assert out.shape == (T, 4, 44, 58)

    def test_batch_statistics_would_change_the_motion(self):
        # the failure the default guards against: BatchNorm in training mode moves the estimates and the stats
        module = tiny_module()
        frames = video()
        eval_motion = module.estimate(frames)[0]
        unfrozen = StabilizerModule(tiny_estimator(), module.planner, train_estimator=True, estimator_bn="train")
        before = _bn_stats(unfrozen.estimator)
        unfrozen.train()
        assert unfrozen.estimator.localization.features[0][1].training
        assert (unfrozen.estimate(frames)[0] - eval_motion).abs().max() > 1e-3
        assert any(not torch.equal(new, old) for new, old in zip(_bn_stats(unfrozen.estimator), before, strict=True))

    def test_train_estimator_gets_gradients_with_bn_in_eval(self):
        model = Wrapper(StabilizerModule(tiny_estimator(), PathSmoothingPlanner(EWMA(0.3), "similarity"),
                                         train_estimator=True))
        frames = video()
        eval_motion = model.stabilizer.estimate(frames)[0]
        before = _bn_stats(model.stabilizer.estimator)
        model.train()
        assert model.stabilizer.estimator.training
        assert not any(isinstance(m, nn.BatchNorm2d) and m.training for m in model.stabilizer.estimator.modules())
        torch.testing.assert_close(model.stabilizer.estimate(frames)[0], eval_motion, atol=0.0, rtol=0.0)
        model(frames).square().mean().backward()
        localization = model.stabilizer.estimator.localization
        for param in (localization.features[0][0].weight, localization.head[-1].weight):
            assert param.grad is not None and float(param.grad.abs().sum()) > 0.0
        for new, old in zip(_bn_stats(model.stabilizer.estimator), before, strict=True):
            assert torch.equal(new, old)
        model.eval()
        assert not model.stabilizer.estimator.training

    def test_errors(self):
        with pytest.raises(ValueError, match="estimator_bn"):
            StabilizerModule(tiny_estimator(), LagAveragePlanner(3), estimator_bn="frozen")


def _devices() -> List[str]:
    return ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(),
                                                                  reason="no CUDA device"))]


class TestDtypes:
    # half-precision video is processed in float32 and rounded once at the end: against the float32 module on
    # the same (rounded) frames, the output differs by at most half a unit in the last place of values in
    # [0, 1] (float16: 2**-11, bfloat16: 2**-8)
    TOLERANCE = {torch.float16: 2.0 ** -11, torch.bfloat16: 2.0 ** -8}

    @pytest.mark.parametrize("device", _devices())
    @pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
    def test_half_precision_input(self, dtype, device):
        module = tiny_module().to(device)
        frames = video().to(device, dtype)
        out = module(frames)
        assert out.dtype == dtype and out.device.type == device
        reference = module(frames.float())
        torch.testing.assert_close(out.float(), reference, atol=self.TOLERANCE[dtype], rtol=0.0)

    @pytest.mark.parametrize("device", _devices())
    def test_bfloat16_autocast(self, device):
        model = Wrapper(build_stabilizer(DEFAULT_METHOD, estimator=tiny_estimator(), fps=30)).to(device)
        frames = video().to(device)
        reference = model.stabilizer(frames)
        with torch.autocast(device, torch.bfloat16):
            stable = model.stabilizer(frames)
            out = model(frames)
        # the stabiliser runs with autocast off: float32 out, the same as without autocast;
        # the user's layers after it run in bfloat16
        assert stable.dtype == torch.float32
        torch.testing.assert_close(stable, reference, atol=1e-6, rtol=0.0)
        assert out.dtype == torch.bfloat16
        model.train()
        with torch.autocast(device, torch.bfloat16):
            model(frames).float().square().mean().backward()
        assert model.conv.weight.grad is not None

    @pytest.mark.parametrize("device", _devices())
    def test_float64_input_float32_weights(self, device):
        module = tiny_module().to(device)
        frames = video().to(device)
        out = module(frames.double())
        assert out.dtype == torch.float64
        # the same motion (the network sees the same float32 frames), planned and rendered in float64
        torch.testing.assert_close(out, module(frames).double(), atol=1e-4, rtol=0.0)

    def test_float64_weights_float32_input(self):
        module = tiny_module().double()
        out = module(video())
        assert out.dtype == torch.float32
        torch.testing.assert_close(out, tiny_module()(video()), atol=1e-4, rtol=0.0)
