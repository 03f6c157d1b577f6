"""stn_stab.export: TorchScript, torch.export (no stored example input) and ONNX, each against the eager module."""

import importlib.util
import os
import subprocess
import sys
import textwrap

import pytest
import torch

from stn_stab.export import (
    build_for_export,
    example_video,
    export_onnx,
    export_program,
    export_torchscript,
    onnx_friendly_linalg,
    solve_gauss_jordan,
)

SHAPE = (6, 72, 96)  # T, H, W of the exported graphs

TORCH_ONLY = textwrap.dedent("""
    import sys
    class Block:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("stn_stab", "kornia", "lightning"):
                raise ImportError(name + " blocked")
    sys.meta_path.insert(0, Block())
    import torch
    program = torch.export.load(sys.argv[1])
    assert program.example_inputs is None
    video = torch.load(sys.argv[2])
    with torch.no_grad():
        torch.save(program.module()(video), sys.argv[3])
""")


@pytest.fixture(scope="module")
def module():
    # the crop-mode system: its export takes a third of the default's
    return build_for_export(30.0, "translation-filter")


@pytest.fixture(scope="module")
def program_file(module, tmp_path_factory):
    path = str(tmp_path_factory.mktemp("pt2") / "stabilizer.pt2")
    export_program(module, path, SHAPE)
    return path


class TestSolveGaussJordan:
    @pytest.mark.parametrize("n", [2, 3, 8])
    def test_matches_linalg_solve(self, n):
        gen = torch.Generator().manual_seed(n)
        a = torch.randn(4, n, n, generator=gen, dtype=torch.float64)
        b = torch.randn(4, n, generator=gen, dtype=torch.float64)
        torch.testing.assert_close(solve_gauss_jordan(a, b), torch.linalg.solve(a, b), atol=1e-10, rtol=0.0)
        matrix = torch.randn(4, n, 3, generator=gen, dtype=torch.float64)
        torch.testing.assert_close(solve_gauss_jordan(a, matrix), torch.linalg.solve(a, matrix), atol=1e-10,
                                   rtol=0.0)

    def test_needs_pivoting(self):
        a = torch.tensor([[0.0, 1.0, 2.0], [1.0, 0.0, 3.0], [4.0, -3.0, 8.0]], dtype=torch.float64)
        b = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
        torch.testing.assert_close(solve_gauss_jordan(a, b), torch.linalg.solve(a, b), atol=1e-12, rtol=0.0)

    def test_patch_is_scoped(self):
        solve = torch.linalg.solve
        with onnx_friendly_linalg():
            assert torch.linalg.solve is not solve
            a = torch.eye(3, dtype=torch.float64) * 2
            torch.testing.assert_close(torch.linalg.inv(a), torch.eye(3, dtype=torch.float64) / 2)
        assert torch.linalg.solve is solve


class TestExportProgram:
    def test_small_file_without_example_input(self, program_file):
        loaded = torch.export.load(program_file)
        assert loaded.example_inputs is None
        # the graph and the float32 weights (2.2 M parameters: 8.7 MB); a stored example input would add
        # 4 bytes per input value
        assert os.path.getsize(program_file) < 16e6
        assert not [f for f in os.listdir(os.path.dirname(program_file)) if ".tmp" in f]
        umask = os.umask(0)
        os.umask(umask)
        assert os.stat(program_file).st_mode & 0o777 == 0o666 & ~umask

    def test_matches_eager(self, program_file, module):
        video = example_video(*SHAPE) * 0.5 + 0.25
        with torch.no_grad():
            torch.testing.assert_close(torch.export.load(program_file).module()(video), module(video),
                                       atol=1e-5, rtol=0.0)

    @pytest.mark.slow  # a fresh interpreter importing torch
    def test_loads_with_torch_only(self, program_file, module, tmp_path):
        video = example_video(*SHAPE).flip(0)
        torch.save(video, tmp_path / "video.pt")
        script = tmp_path / "run.py"
        script.write_text(TORCH_ONLY)
        env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
        result = subprocess.run([sys.executable, str(script), program_file, str(tmp_path / "video.pt"),
                                 str(tmp_path / "out.pt")], capture_output=True, text=True, env=env,
                                cwd=tmp_path, timeout=300)
        assert result.returncode == 0, result.stderr[-2000:]
        with torch.no_grad():
            torch.testing.assert_close(torch.load(tmp_path / "out.pt"), module(video), atol=1e-5, rtol=0.0)

    def test_errors(self, module, tmp_path):
        with pytest.raises(FileNotFoundError, match="folder"):
            export_program(module, str(tmp_path / "nowhere" / "x.pt2"), SHAPE)
        with pytest.raises(ValueError, match="2 frames"):
            example_video(1, 72, 96)
        with pytest.raises(ValueError, match="16x16"):
            example_video(4, 8, 96)


class TestExportTorchScript:
    def test_matches_eager(self, module, tmp_path):
        path = str(tmp_path / "stabilizer.pt")
        export_torchscript(module, path)
        video = torch.rand(5, 3, 60, 80, generator=torch.Generator().manual_seed(3))
        loaded = torch.jit.load(path)
        with torch.no_grad(), torch.jit.optimized_execution(False):
            torch.testing.assert_close(loaded(video), module(video), atol=1e-5, rtol=0.0)


HAS_ONNX = all(importlib.util.find_spec(name) is not None for name in ("onnx", "onnxscript", "onnxruntime"))


@pytest.mark.slow  # the ONNX conversion of the whole graph takes minutes
@pytest.mark.skipif(not HAS_ONNX, reason="needs the [onnx] extra and onnxruntime")
class TestExportOnnx:
    def test_onnxruntime_matches_eager(self, module, tmp_path):
        import onnxruntime

        path = str(tmp_path / "stabilizer.onnx")
        export_onnx(module, path, SHAPE)
        session = onnxruntime.InferenceSession(path, providers=["CPUExecutionProvider"])
        assert [i.name for i in session.get_inputs()] == ["video"]
        video = example_video(*SHAPE).flip(0)
        (out,) = session.run(None, {"video": video.numpy()})
        with torch.no_grad():
            torch.testing.assert_close(torch.from_numpy(out), module(video), atol=1e-4, rtol=0.0)
