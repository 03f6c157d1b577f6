"""The training entry point: LightningCLI from YAML, fast_dev_run, and (slow) 2-process DDP on CPU."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from stn_stab.motion.checkpoint import load_localization

ROOT = Path(__file__).resolve().parents[2]


def _small_config(tmp_path: Path, **trainer) -> Path:
    config = yaml.safe_load((ROOT / "configs" / "fit.yaml").read_text())
    config["trainer"].update({"default_root_dir": str(tmp_path), "max_steps": 2, "val_check_interval": 2,
                              "limit_val_batches": 1, "log_every_n_steps": 1, "enable_progress_bar": False})
    config["trainer"]["logger"]["init_args"]["save_dir"] = str(tmp_path)
    config["trainer"]["callbacks"][0]["init_args"]["dirpath"] = str(tmp_path / "previews")
    config["trainer"]["callbacks"][1]["init_args"]["path"] = str(tmp_path / "stn.pt")
    config["trainer"].update(trainer)
    config["data"].update({"num_procedural_images": 4, "train_length": 16, "val_length": 8, "batch_size": 4,
                           "num_workers": 0})
    config["model"]["net"]["init_args"]["widths"] = [8, 8, 8, 8]
    config["model"]["net"]["init_args"]["hidden"] = 16
    path = tmp_path / "fit.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


class TestFitCLI:
    def test_shipped_config_parses(self):
        from stn_stab.fit import main

        with pytest.raises(SystemExit) as info:
            main(["--config", str(ROOT / "configs" / "fit.yaml"), "--print_config"])
        assert info.value.code == 0

    def test_fast_dev_run_trains_and_exports(self, tmp_path):
        from stn_stab.fit import main

        config = _small_config(tmp_path)
        cli = main(["--config", str(config)])
        assert cli.trainer.global_step == 2
        exported = load_localization(str(tmp_path / "stn.pt"))
        assert exported.head[-1].out_features == 8
        out = exported(torch.rand(1, 3, 120, 160), torch.rand(1, 3, 120, 160))
        assert torch.isfinite(out).all()
        assert any((tmp_path / "previews").glob("*.png"))

    def test_fast_dev_run_flag(self, tmp_path):
        from stn_stab.fit import main

        cli = main(["--config", str(_small_config(tmp_path)), "--trainer.fast_dev_run", "1"])
        assert cli.trainer.global_step == 1


@pytest.mark.slow
class TestDistributed:
    def test_ddp_two_cpu_processes(self, tmp_path):
        config = _small_config(tmp_path, strategy="ddp", devices=2, accelerator="cpu", max_steps=3,
                               val_check_interval=3)
        env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
        proc = subprocess.run([sys.executable, "-m", "stn_stab.fit", "--config", str(config)], cwd=tmp_path,
                              env=env, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert "world_size: 2" in proc.stderr or "distributed_backend=gloo" in proc.stderr
        assert (tmp_path / "stn.pt").exists()
