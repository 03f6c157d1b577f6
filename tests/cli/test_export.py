import os
import subprocess
import sys
import textwrap
import warnings

import pytest
import torch

from stn_stab.__main__ import main
from stn_stab.cli.export import export_scripted
from stn_stab.motion.estimator import MotionEstimator
from stn_stab.systems import DEFAULT_METHOD, build_stabilizer

# Runs in a fresh interpreter without site (-S) or the environment / cwd (-I): only torch's own
# site-packages folder goes on sys.path, .pth files (the editable install of stn_stab) are not read, and
# a meta-path hook refuses stn_stab and kornia outright, so the file can only be using torch.
LOADER = textwrap.dedent("""
    import sys
    sys.path.append(sys.argv[1])

    class Refuse:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("stn_stab", "kornia"):
                raise ImportError("blocked: " + name)
            return None

    sys.meta_path.insert(0, Refuse())
    for name in ("stn_stab", "kornia"):
        try:
            __import__(name)
        except ImportError:
            print(name, "not importable")
        else:
            raise SystemExit(name + " must not be importable here")
    import torch
    module = torch.jit.load(sys.argv[2])
    video = torch.load(sys.argv[3])
    torch.save(module(video), sys.argv[4])
    print("ran", tuple(video.shape))
""")


def clip(frames: int = 5, height: int = 60, width: int = 80) -> torch.Tensor:
    return torch.rand(frames, 3, height, width, generator=torch.Generator().manual_seed(0))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("export") / "stabilizer.pt")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        scripted = export_scripted(path)
    return path, scripted


@pytest.fixture(scope="module")
def eager():
    estimator = MotionEstimator.pretrained(refine_iterations=1)
    return build_stabilizer(DEFAULT_METHOD, estimator=estimator).eval()


class TestExportScripted:
    def test_writes_a_loadable_file(self, exported, eager):
        path, _ = exported
        assert os.path.getsize(path) > 1_000_000                 # the weights are in it
        assert not os.path.exists(path + ".tmp")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            loaded = torch.jit.load(path)
        video = clip()
        with torch.no_grad():
            expected = eager(video)
        with torch.jit.optimized_execution(False):      # skip the profiling runs: same result, faster
            torch.testing.assert_close(loaded(video), expected, atol=1e-5, rtol=0.0)

    @pytest.mark.slow   # a fresh interpreter importing torch: about 5 s here
    def test_loads_without_stn_stab(self, exported, eager, tmp_path):
        path, _ = exported
        video = clip(6, 72, 96)
        torch.save(video, str(tmp_path / "video.pt"))
        torch_site = os.path.dirname(os.path.dirname(os.path.abspath(torch.__file__)))
        env = {"PATH": os.environ.get("PATH", ""), "OMP_NUM_THREADS": "1"}
        result = subprocess.run(
            [sys.executable, "-S", "-I", "-W", "ignore", "-c", LOADER, torch_site, path,
             str(tmp_path / "video.pt"), str(tmp_path / "out.pt")],
            cwd=str(tmp_path), env=env, capture_output=True, text=True, timeout=120)
        assert result.returncode == 0, result.stderr
        assert "stn_stab not importable" in result.stdout and "kornia not importable" in result.stdout
        out = torch.load(str(tmp_path / "out.pt"))
        with torch.no_grad():
            expected = eager(video)
        assert out.shape == expected.shape == (6, 3, 66, 88)
        torch.testing.assert_close(out, expected, atol=1e-5, rtol=0.0)

    def test_missing_folder(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="folder"):
            export_scripted(str(tmp_path / "nowhere" / "stabilizer.pt"))


class TestExportCommand:
    def test_cli(self, tmp_path, capsys):
        path = str(tmp_path / "translation.pt")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            code = main(["export", "-o", path, "--method", "translation-filter", "--filter", "kalman",
                         "--refine", "0"])
        assert code == 0 and os.path.isfile(path)
        assert "TorchScript" in capsys.readouterr().out
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            loaded = torch.jit.load(path)
        video = clip(4)
        module = build_stabilizer("translation-filter", "kalman", estimator=MotionEstimator.pretrained()).eval()
        with torch.no_grad(), torch.jit.optimized_execution(False):
            torch.testing.assert_close(loaded(video), module(video), atol=1e-5, rtol=0.0)

    def test_cli_error(self, tmp_path, capsys):
        code = main(["export", "-o", str(tmp_path / "nowhere" / "x.pt")])
        assert code == 2
        assert "error" in capsys.readouterr().err
