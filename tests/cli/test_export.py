import os
import subprocess
import sys
import textwrap
import warnings

import pytest
import torch

from stn_stab.__main__ import main
from stn_stab.cli.export import export_program, export_scripted, parse_size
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
    if sys.argv[2].endswith(".pt2"):
        module = torch.export.load(sys.argv[2]).module()
    else:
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
    return build_stabilizer(DEFAULT_METHOD).eval()  # the default estimator, as the export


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
        out = run_without_stn_stab(path, video, tmp_path)
        with torch.no_grad():
            expected = eager(video)
        assert out.shape == expected.shape == (6, 3, 66, 88)
        # float32: the keyframe composition (a 3x3 solve per frame) carries the network's scripted-vs-eager
        # rounding into the warp; measured 3.8e-5 at most (0.01 of a grey level)
        torch.testing.assert_close(out, expected, atol=1e-4, rtol=0.0)

    def test_missing_folder(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="folder"):
            export_scripted(str(tmp_path / "nowhere" / "stabilizer.pt"))


def run_without_stn_stab(path: str, video: torch.Tensor, folder) -> torch.Tensor:
    torch.save(video, str(folder / "video.pt"))
    torch_site = os.path.dirname(os.path.dirname(os.path.abspath(torch.__file__)))
    env = {"PATH": os.environ.get("PATH", ""), "OMP_NUM_THREADS": "1"}
    result = subprocess.run(
        [sys.executable, "-S", "-I", "-W", "ignore", "-c", LOADER, torch_site, path,
         str(folder / "video.pt"), str(folder / "out.pt")],
        cwd=str(folder), env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "stn_stab not importable" in result.stdout and "kornia not importable" in result.stdout
    return torch.load(str(folder / "out.pt"))


@pytest.fixture(scope="module")
def program(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("program") / "stabilizer.pt2")
    return path, export_program(path, 6, 72, 96)


class TestExportProgram:
    def test_matches_eager(self, program, eager):
        path, _ = program
        assert os.path.getsize(path) > 1_000_000 and not os.path.exists(path + ".tmp")
        video = clip(6, 72, 96)
        with torch.no_grad():
            expected = eager(video)
            out = torch.export.load(path).module()(video)
        assert out.shape == expected.shape == (6, 3, 66, 88)
        torch.testing.assert_close(out, expected, atol=1e-4, rtol=0.0)

    def test_value_checks_become_runtime_asserts(self, program):
        video = clip(6, 72, 96)
        video[2, :, 10, 10] = float("nan")  # non-finite motion reaches the smoother's finiteness check
        with pytest.raises(RuntimeError, match="NaN"):
            program[1].module()(video)

    def test_other_shapes_are_refused(self, program):
        with pytest.raises(Exception, match="shape|size|expected"):
            program[1].module()(clip(7, 72, 96))

    @pytest.mark.slow   # a fresh interpreter importing torch
    def test_loads_without_stn_stab(self, program, eager, tmp_path):
        video = clip(6, 72, 96)
        out = run_without_stn_stab(program[0], video, tmp_path)
        with torch.no_grad():
            torch.testing.assert_close(out, eager(video), atol=1e-4, rtol=0.0)

    def test_bad_arguments(self, tmp_path):
        with pytest.raises(ValueError, match="frames"):
            export_program(str(tmp_path / "x.pt2"), 1, 72, 96)
        with pytest.raises(FileNotFoundError, match="folder"):
            export_program(str(tmp_path / "nowhere" / "x.pt2"), 6, 72, 96)
        assert parse_size("640x360") == (360, 640)
        with pytest.raises(ValueError, match="640x360"):
            parse_size("640-360")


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

    def test_cli_chained_lag_motion(self, tmp_path):
        path = str(tmp_path / "ewma.pt")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            assert main(["export", "-o", path, "--method", "translation-ewma", "--lag-motion", "chained"]) == 0
            loaded = torch.jit.load(path)
        assert loaded.lag_motion == "chained"
        video = clip(4)
        module = build_stabilizer("translation-ewma", estimator=MotionEstimator.pretrained(full_frame=False),
                                  lag_motion="chained").eval()
        with torch.no_grad(), torch.jit.optimized_execution(False):
            torch.testing.assert_close(loaded(video), module(video), atol=1e-4, rtol=0.0)

    @pytest.mark.parametrize("still_camera", ["on", "off"])
    def test_cli_still_camera(self, tmp_path, still_camera):
        path = str(tmp_path / f"still_{still_camera}.pt")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            assert main(["export", "-o", path, "--method", "translation-filter", "--still-camera", still_camera]) == 0
            loaded = torch.jit.load(path)
        assert loaded.planner.still_camera == still_camera
        video = clip(4)
        module = build_stabilizer("translation-filter", estimator=MotionEstimator.pretrained(full_frame=False),
                                  still_camera=still_camera).eval()
        with torch.no_grad(), torch.jit.optimized_execution(False):
            torch.testing.assert_close(loaded(video), module(video), atol=1e-4, rtol=0.0)

    def test_cli_program(self, tmp_path, capsys):
        path = str(tmp_path / "stabilizer.pt2")
        assert main(["export", "-o", path, "--frames", "5", "--size", "80x60"]) == 0
        assert "torch.export" in capsys.readouterr().out
        video = clip(5, 60, 80)
        module = build_stabilizer(DEFAULT_METHOD).eval()
        with torch.no_grad():
            # the exported graph decomposes some ops (running sums, warps) differently: ~1e-5 (0.003 grey levels)
            torch.testing.assert_close(torch.export.load(path).module()(video), module(video), atol=1e-4, rtol=0.0)

    def test_cli_bad_size(self, tmp_path, capsys):
        assert main(["export", "-o", str(tmp_path / "x.pt2"), "--size", "big"]) == 2
        assert "--size" in capsys.readouterr().err

    def test_cli_error(self, tmp_path, capsys):
        code = main(["export", "-o", str(tmp_path / "nowhere" / "x.pt")])
        assert code == 2
        assert "error" in capsys.readouterr().err


class TestExportSmoothingUnits:
    """--cutoff-hz / --window-s reach the library's build_for_export; --fps defaults to None (it warns)."""

    def _recorded(self, monkeypatch, tmp_path, *argv):
        from stn_stab import export as library_export

        calls = []

        def recording(fps, *args, **kwargs):
            calls.append((fps, kwargs))
            raise ValueError("recorded")  # stop before the network loads

        monkeypatch.setattr(library_export, "build_for_export", recording)
        assert main(["export", "-o", str(tmp_path / "m.pt"), "--method", "translation-filter", *argv]) == 2
        return calls[0]

    def test_cutoff_hz(self, monkeypatch, tmp_path):
        fps, kwargs = self._recorded(monkeypatch, tmp_path, "--cutoff-hz", "1.5", "--fps", "24")
        assert fps == 24.0 and kwargs == {"cutoff_hz": 1.5, "window_s": None}

    def test_window_s_and_default_fps(self, monkeypatch, tmp_path):
        fps, kwargs = self._recorded(monkeypatch, tmp_path, "--filter", "moving_average", "--window-s", "0.5")
        assert fps is None and kwargs == {"cutoff_hz": None, "window_s": 0.5}

    def test_level_excludes_the_units(self, tmp_path, capsys):
        with pytest.raises(SystemExit):
            main(["export", "-o", str(tmp_path / "m.pt"), "--level", "60", "--cutoff-hz", "1"])
        assert "not allowed with argument" in capsys.readouterr().err
