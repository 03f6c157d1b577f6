import pytest
import torch

from stn_stab.checks import check_all, check_finite


class CheckFinite(torch.nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        check_finite(x, "x holds NaN or inf")
        return x * 2.0


class TestCheckAll:
    def test_passes_and_raises(self):
        check_all(torch.tensor([True, True]), "never")
        with pytest.raises(ValueError, match="one false"):
            check_all(torch.tensor([True, False]), "one false")


class TestCheckFinite:
    @pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
    def test_eager(self, bad):
        check_finite(torch.zeros(3), "never")
        with pytest.raises(ValueError, match="NaN or inf"):
            CheckFinite()(torch.tensor([0.0, bad]))

    def test_scripted(self):
        scripted = torch.jit.script(CheckFinite())
        assert torch.equal(scripted(torch.ones(2)), torch.full((2,), 2.0))
        with pytest.raises(torch.jit.Error, match="NaN or inf"):
            scripted(torch.tensor([float("nan"), 1.0]))

    def test_exported_program_asserts_at_run_time(self):
        program = torch.export.export(CheckFinite(), (torch.ones(2),), strict=False)
        assert torch.equal(program.module()(torch.ones(2)), torch.full((2,), 2.0))
        with pytest.raises(RuntimeError, match="NaN or inf"):
            program.module()(torch.tensor([float("nan"), 1.0]))
