"""The training entry points: LightningCLI from YAML (``stn_stab.fit``, ``stn_stab.train fit|validate|test``),
checkpoints and resume, the versioned weights export, ``.ckpt`` loading, and (slow) 2-process DDP on CPU."""

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from stn_stab.data.random_warp_pairs import ProceduralSource
from stn_stab.motion.checkpoint import load_localization
from stn_stab.motion.estimator import MotionEstimator

ROOT = Path(__file__).resolve().parents[2]


def _callback(config: dict, name: str) -> dict:
    (entry,) = [c for c in config["trainer"]["callbacks"] if c["class_path"].endswith(name)]
    entry.setdefault("init_args", {})
    return entry["init_args"]


def _small_config(tmp_path: Path, name: str = "fit.yaml", export_path: bool = True, **trainer) -> Path:
    config = yaml.safe_load((ROOT / "configs" / "fit.yaml").read_text())
    config["trainer"].update({"default_root_dir": str(tmp_path), "max_steps": 2, "val_check_interval": 2,
                              "limit_val_batches": 1, "log_every_n_steps": 1, "enable_progress_bar": False})
    config["trainer"]["logger"]["init_args"]["save_dir"] = str(tmp_path)
    _callback(config, "AlignmentPreview")["dirpath"] = str(tmp_path / "previews")
    if export_path:
        _callback(config, "ExportWeights")["path"] = str(tmp_path / "stn.pt")
    config["trainer"].update(trainer)
    config["data"].update({"num_procedural_images": 4, "train_length": 16, "val_length": 8, "batch_size": 4,
                           "num_workers": 0, "progress": False})
    config["model"]["net"]["init_args"]["widths"] = [8, 8, 8, 8]
    config["model"]["net"]["init_args"]["hidden"] = 16
    path = tmp_path / name
    path.write_text(yaml.safe_dump(config))
    return path


def _logged_train_steps(version_dir: Path) -> list:
    with open(version_dir / "metrics.csv") as handle:
        return sorted({int(row["step"]) for row in csv.DictReader(handle) if row.get("train/loss")})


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

    def test_checkpoint_and_versioned_weights(self, tmp_path):
        # a short run (far below the 500-step checkpoint interval) still leaves a .ckpt, and the weights go
        # next to the logger's version instead of a fixed path that each run overwrites
        from stn_stab.fit import main

        config = _small_config(tmp_path, export_path=False, max_steps=3, val_check_interval=3)
        main(["--config", str(config)])
        main(["--config", str(config)])
        for version in ("version_0", "version_1"):
            folder = tmp_path / "alignment" / version
            assert (folder / "checkpoints" / "last.ckpt").is_file()
            assert load_localization(str(folder / "stn_default.pt")).head[-1].out_features == 8


class TestTrainCLI:
    def test_subcommands_parse(self):
        from stn_stab.train import main

        for command in ("fit", "validate", "test"):
            with pytest.raises(SystemExit) as info:
                main([command, "--config", str(ROOT / "configs" / "fit.yaml"), "--print_config"])
            assert info.value.code == 0

    def test_fit_resume_and_ckpt_loading(self, tmp_path):
        from stn_stab.train import main

        config = yaml.safe_load(_small_config(tmp_path).read_text())
        config["trainer"].update({"max_steps": 5, "val_check_interval": 5})
        for entry in config["trainer"]["callbacks"]:
            if entry["class_path"].endswith("StepCheckpoint"):
                entry["init_args"]["every_n_train_steps"] = 3
            if entry["class_path"].endswith("ExportWeights"):
                entry["init_args"]["half"] = False
        path = tmp_path / "resume.yaml"
        path.write_text(yaml.safe_dump(config))

        first = main(["fit", "--config", str(path)])
        assert first.trainer.global_step == 5
        checkpoints = tmp_path / "alignment" / "version_0" / "checkpoints"
        assert (checkpoints / "step0000003.ckpt").is_file() and (checkpoints / "last.ckpt").is_file()
        assert _logged_train_steps(tmp_path / "alignment" / "version_0") == [0, 1, 2, 3, 4]

        # the .ckpt loads into the motion estimator and gives the outputs of the exported weights
        ckpt_net = load_localization(str(checkpoints / "last.ckpt"))
        exported = load_localization(str(tmp_path / "stn.pt"))
        ref, cur = torch.rand(2, 2, 3, 120, 160, generator=torch.Generator().manual_seed(0))
        torch.testing.assert_close(ckpt_net(ref, cur), exported(ref, cur), atol=0.0, rtol=0.0)
        frames = torch.rand(4, 3, 48, 64, generator=torch.Generator().manual_seed(1))
        from_ckpt = MotionEstimator.pretrained(weights=str(checkpoints / "last.ckpt"))(frames)
        from_pt = MotionEstimator.pretrained(weights=str(tmp_path / "stn.pt"))(frames)
        torch.testing.assert_close(from_ckpt, from_pt, atol=0.0, rtol=0.0)

        # resume from step 3, as after an interruption: only steps 3 and 4 run, from the saved optimiser and
        # schedule (AdamW counts 5 steps, not the 2 of a fresh run). The weights are not bit-equal to the
        # uninterrupted run's: the pair datasets are not stateful, so the resumed epoch restarts its batch order.
        resumed = main(["fit", "--config", str(path), "--ckpt_path", str(checkpoints / "step0000003.ckpt")])
        assert resumed.trainer.global_step == 5
        assert _logged_train_steps(tmp_path / "alignment" / "version_1") == [3, 4]
        optimizer = resumed.trainer.optimizers[0]
        assert {int(state["step"]) for state in optimizer.state.values()} == {5}
        assert resumed.trainer.lr_scheduler_configs[0].scheduler.last_epoch == 5

        tested = main(["test", "--config", str(path), "--ckpt_path", str(checkpoints / "last.ckpt")])
        assert "test/corner_px" in tested.trainer.callback_metrics
        validated = main(["validate", "--config", str(path), "--ckpt_path", str(checkpoints / "last.ckpt")])
        assert "val/corner_px" in validated.trainer.callback_metrics

    def test_ckpt_errors(self, tmp_path):
        torch.save({"state_dict": {}}, tmp_path / "other.ckpt")
        with pytest.raises(ValueError, match="AlignmentModule"):
            load_localization(str(tmp_path / "other.ckpt"))


class TestProceduralProgress:
    def test_same_pool_with_a_progress_bar(self, capsys):
        from lightning_modules.datamodules import ProgressProceduralSource

        shown = ProgressProceduralSource(3, 24, 32, seed=5, progress=True)
        plain = ProceduralSource(3, 24, 32, seed=5)
        for i in range(3):
            assert torch.equal(shown[i], plain[i])
        assert "procedural images" in capsys.readouterr().err
        ProgressProceduralSource(2, 24, 32, seed=5, progress=False)[0]
        assert "procedural images" not in capsys.readouterr().err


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


class TestStepCheckpoint:
    def test_last_ckpt_holds_the_final_step(self, tmp_path):
        # ModelCheckpoint(save_last=True) alone leaves last.ckpt at step 3 of a 5-step run saving every 3 steps
        from stn_stab.fit import main

        config = yaml.safe_load(_small_config(tmp_path).read_text())
        config["trainer"].update({"max_steps": 5, "val_check_interval": 5})
        _callback(config, "StepCheckpoint")["every_n_train_steps"] = 3
        path = tmp_path / "c.yaml"
        path.write_text(yaml.safe_dump(config))
        main(["--config", str(path)])
        checkpoints = tmp_path / "alignment" / "version_0" / "checkpoints"
        assert torch.load(checkpoints / "step0000003.ckpt", weights_only=False)["global_step"] == 3
        assert torch.load(checkpoints / "last.ckpt", weights_only=False)["global_step"] == 5
