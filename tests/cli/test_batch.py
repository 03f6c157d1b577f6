"""``stn-stab batch`` / ``python -m stn_stab.batch``: the manifest, resuming, failures, and DDP against one process.

The clips are tiny (96x72, 8-12 frames, libx264) and stabilised with translation-filter, the fastest system.
The distributed runs are subprocesses (Lightning's DDP launcher starts the other ranks by re-running the command
line), under a timeout; they take long on a busy 2-core machine and are marked slow.
"""

import json
import os
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest
import torch

from callbacks.batch_writer import ManifestWriter
from lightning_modules import batch_stabilize as bs
from stn_stab.cli.batch import cli_args, summary_table
from stn_stab.cli.batch import main as batch_main

METHOD = ["--method", "translation-filter"]
TIMEOUT_S = 600


def row(name: str, status: str = bs.DONE, output: str = "", **extra) -> dict:
    return {"input": name, "output": output, "status": status, "frames": 10, "seconds": 1.0, "crop": None,
            "warnings": [], "error": None, **extra}


@pytest.fixture(scope="module")
def six_clips(tmp_path_factory, helpers) -> str:
    """A folder of 6 shaky clips of 8-12 frames at 96x72."""
    folder = tmp_path_factory.mktemp("batch_clips")
    for i in range(6):
        helpers.encode_clip(str(folder / f"clip{i}.mp4"), helpers.scene_frames(8 + (i % 3) * 2, seed=i, shaky=True))
    return str(folder)


@pytest.fixture
def torch_threads_kept():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


class TestManifestFiles:
    def test_read_rows_drops_a_cut_last_line(self, tmp_path):
        path = tmp_path / "m.jsonl"
        path.write_text(json.dumps(row("a")) + "\n" + '{"input": "b", "sta')
        assert [r["input"] for r in bs.read_rows(str(path))] == ["a"]

    def test_read_rows_of_no_file(self, tmp_path):
        assert bs.read_rows(str(tmp_path / "none.jsonl")) == []

    def test_merge_keeps_the_later_row_per_input_sorted(self):
        merged = bs.merge_rows([row("b", bs.FAILED), row("a")], [row("b")])
        assert [(r["input"], r["status"]) for r in merged] == [("a", bs.DONE), ("b", bs.DONE)]

    def test_consolidate_merges_the_parts_and_removes_them(self, tmp_path):
        manifest = str(tmp_path / "manifest.jsonl")
        bs.write_rows(manifest, [row("a", bs.FAILED), row("c")])
        bs.append_row(bs.part_path(manifest, 1), row("a"))
        bs.append_row(bs.part_path(manifest, 0), row("b"))
        assert bs.part_paths(manifest) == [bs.part_path(manifest, 0), bs.part_path(manifest, 1)]
        rows = bs.consolidate(manifest)
        assert [(r["input"], r["status"]) for r in rows] == [("a", bs.DONE), ("b", bs.DONE), ("c", bs.DONE)]
        assert bs.read_rows(manifest) == rows
        assert bs.part_paths(manifest) == []
        assert sorted(os.listdir(tmp_path)) == ["manifest.jsonl"]  # no temporary file left

    def test_done_needs_the_output(self, tmp_path):
        output = tmp_path / "out.mp4"
        assert not bs.is_done(row("a", output=str(output)))
        output.write_bytes(b"x")
        assert bs.is_done(row("a", output=str(output)))
        assert not bs.is_done(row("a", bs.FAILED, output=str(output)))


class TestManifestWriter:
    def test_needs_a_manifest(self):
        with pytest.raises(ValueError, match="manifest"):
            ManifestWriter()._manifest(SimpleNamespace(datamodule=None))

    def test_appends_rows_to_its_ranks_part(self, tmp_path):
        writer = ManifestWriter(str(tmp_path / "m.jsonl"))
        trainer = SimpleNamespace(global_rank=3)
        writer.write_on_batch_end(trainer, None, row("a"), None, None, 0, 0)
        writer.write_on_batch_end(trainer, None, None, None, None, 1, 0)  # a placeholder's
        assert bs.read_rows(bs.part_path(str(tmp_path / "m.jsonl"), 3)) == [row("a")] == writer.rows


class TestListVideos:
    def test_folders_keep_relative_paths(self, tmp_path):
        (tmp_path / "in" / "sub").mkdir(parents=True)
        for name in ("in/b.mkv", "in/sub/a.avi", "in/notes.txt", "c.mov"):
            (tmp_path / name).write_bytes(b"x")
        items = bs.list_videos([str(tmp_path / "in"), str(tmp_path / "c.mov")], str(tmp_path / "out"))
        outputs = [os.path.relpath(i["output"], tmp_path / "out") for i in items]
        assert outputs == ["b.mkv", os.path.join("sub", "a.mp4"), "c.mov"]  # .avi is not written: .mp4
        assert [i["index"] for i in items] == [0, 1, 2]

    def test_two_inputs_onto_one_output(self, tmp_path):
        for name in ("x/a.mp4", "y/a.mp4"):
            (tmp_path / name).parent.mkdir(exist_ok=True)
            (tmp_path / name).write_bytes(b"x")
        with pytest.raises(ValueError, match="both be written"):
            bs.list_videos([str(tmp_path / "x/a.mp4"), str(tmp_path / "y/a.mp4")], str(tmp_path / "out"))

    def test_the_same_file_twice_is_one_item(self, tmp_path):
        (tmp_path / "a.mp4").write_bytes(b"x")
        assert len(bs.list_videos([str(tmp_path / "a.mp4")] * 2, str(tmp_path / "out"))) == 1

    def test_missing_input(self, tmp_path):
        with pytest.raises(FileNotFoundError):
            bs.list_videos([str(tmp_path / "none.mp4")], str(tmp_path))

    def test_no_videos(self, tmp_path):
        with pytest.raises(ValueError, match="no input videos"):
            bs.list_videos([str(tmp_path)], str(tmp_path / "out"))


class TestDataModule:
    def _module(self, tmp_path, world_size: int, num_files: int = 3, done: int = 0):
        for i in range(num_files):
            (tmp_path / f"v{i}.mp4").write_bytes(b"x")
        out = tmp_path / "out"
        out.mkdir()
        dm = bs.VideoFilesDataModule([str(tmp_path / f"v{i}.mp4") for i in range(num_files)], str(out))
        for i in range(done):  # a killed run's rows, in a part file
            (out / f"v{i}.mp4").write_bytes(b"y")
            bs.append_row(bs.part_path(dm.manifest, 1), row(str(tmp_path / f"v{i}.mp4"), output=str(out / f"v{i}.mp4")))
        dm.trainer = SimpleNamespace(world_size=world_size, global_rank=0,
                                     strategy=SimpleNamespace(broadcast=lambda obj, src=0: obj))
        dm.setup("predict")
        return dm

    def test_skips_done_files_of_a_killed_run(self, tmp_path):
        dm = self._module(tmp_path, 1, num_files=3, done=2)
        assert [os.path.basename(i["input"]) for i in dm.pending] == ["v2.mp4"]
        assert dm.num_skipped == 2
        assert bs.part_paths(dm.manifest) == [] and len(bs.read_rows(dm.manifest)) == 2

    def test_pads_with_placeholders_to_one_item_per_rank(self, tmp_path):
        dm = self._module(tmp_path, 4, num_files=3, done=2)
        items = list(dm.predict_dataloader())
        assert len(items) == 4
        assert [i["input"] is None for i in items] == [False, True, True, True]

    @pytest.mark.parametrize("world_size", [2, 3, 4])
    def test_predict_sampler_shards_without_repeats(self, tmp_path, world_size):
        """Lightning's predict-time sampler over the padded list: every rank gets an item, no item twice."""
        from lightning.pytorch.overrides.distributed import UnrepeatedDistributedSamplerWrapper
        from torch.utils.data import SequentialSampler

        dm = self._module(tmp_path, world_size, num_files=5, done=4)
        dataset = dm.predict_dataloader().dataset
        shards = [list(UnrepeatedDistributedSamplerWrapper(SequentialSampler(dataset), num_replicas=world_size,
                                                           rank=rank, shuffle=False)) for rank in range(world_size)]
        assert all(len(shard) >= 1 for shard in shards)
        flat = sorted(i for shard in shards for i in shard)
        assert flat == list(range(len(dataset)))
        assert [dataset[i]["input"] for i in flat].count(None) == world_size - 1

    def test_only_predicts(self, tmp_path):
        dm = bs.VideoFilesDataModule([str(tmp_path)], str(tmp_path))
        with pytest.raises(ValueError, match="only predicts"):
            dm.setup("fit")


class TestPredictStep:
    def test_placeholder_and_repeated_item_give_no_row(self, monkeypatch):
        calls = []
        monkeypatch.setattr(bs, "stabilize_one", lambda i, o, opts: calls.append(i) or {"status": bs.DONE})
        module = bs.BatchStabilizeModule()
        item = {"index": 3, "input": "a.mp4", "output": "b.mp4"}
        assert module.predict_step(dict(bs.PLACEHOLDER)) is None
        assert module.predict_step(item)["status"] == bs.DONE
        assert module.predict_step(item) is None  # a sampler's repeated item: done once
        assert calls == ["a.mp4"]

    def test_an_exception_is_a_failed_row(self, monkeypatch):
        def boom(*args):
            raise RuntimeError("decoder\nbroke")

        monkeypatch.setattr(bs, "stabilize_one", boom)
        result = bs.BatchStabilizeModule().predict_step({"index": 0, "input": "a.mp4", "output": "b.mp4"})
        assert result["status"] == bs.FAILED and result["error"] == "RuntimeError: decoder broke"
        assert result["input"] == "a.mp4" and result["output"] == "b.mp4"

    def test_makes_the_output_folder(self, monkeypatch, tmp_path):
        monkeypatch.setattr(bs, "stabilize_one", lambda i, o, opts: {"status": bs.DONE})
        output = tmp_path / "out" / "sub" / "b.mp4"
        bs.BatchStabilizeModule().predict_step({"index": 0, "input": "a.mp4", "output": str(output)})
        assert output.parent.is_dir()

    def test_device_defaults_to_the_ranks(self):
        assert bs.BatchStabilizeModule().file_options()["device"] == "cpu"
        assert bs.BatchStabilizeModule(device="cuda:1").file_options()["device"] == "cuda:1"

    def test_torch_threads_checked(self):
        with pytest.raises(ValueError, match="torch_threads"):
            bs.BatchStabilizeModule(torch_threads=0)


class TestStabilizeOne:
    def test_a_clip(self, plain_mp4, tmp_path):
        result = bs.stabilize_one(plain_mp4.path, str(tmp_path / "out.mp4"), {"method": "translation-filter",
                                                                              "crop": 0.2, "level": None})
        assert result["status"] == bs.DONE and result["error"] is None
        assert result["frames"] == plain_mp4.num_frames
        assert result["crop"]["size_in"] == [96, 72]
        assert result["crop"]["size_out"][0] < 96 and result["crop"]["size_out"][1] < 72
        assert result["seconds"] > 0

    def test_a_broken_file_is_a_failed_row(self, garbage_mp4, tmp_path):
        result = bs.stabilize_one(garbage_mp4, str(tmp_path / "out.mp4"), {"method": "translation-filter"})
        assert result["status"] == bs.FAILED and "not a video" in result["error"]
        assert not (tmp_path / "out.mp4").exists()


class TestCommandLine:
    def test_options_map_onto_the_config(self, tmp_path):
        args = SimpleNamespace(config=None, inputs=["a.mp4"], output_dir="out", manifest=None, redo=True,
                               method="translation-filter", filter_name=None, level=None, crop=0.2, crf=None,
                               batch_size=None, device=None, torch_threads=1, accelerator=None, devices="2",
                               num_nodes=None, strategy=None, quiet=True)
        argv = cli_args(args)
        pairs = dict(zip(argv[::2], argv[1::2], strict=True))
        assert json.loads(pairs["--data.inputs"]) == [os.path.abspath("a.mp4")]
        assert pairs["--data.skip_done"] == "false" and pairs["--model.crop"] == "0.2"
        assert pairs["--model.torch_threads"] == "1" and pairs["--trainer.enable_progress_bar"] == "false"
        assert (pairs["--trainer.devices"], pairs["--trainer.strategy"], pairs["--trainer.accelerator"]) == \
            ("2", "ddp", "cpu")
        assert "--model.level" not in pairs

    def test_summary_table(self):
        text = summary_table([row("/x/a.mp4", crop={"size_out": [88, 66]}),
                              row("/x/b.mp4", bs.FAILED, frames=None, error="error: broken")])
        lines = text.splitlines()
        assert len(lines) == 3 and "88x66" in lines[1] and "error: broken" in lines[2]

    def test_help(self, capsys):
        from stn_stab.__main__ import main

        with pytest.raises(SystemExit):
            main(["batch", "--help"])
        out = capsys.readouterr().out
        assert all(option in out for option in ("--output-dir", "--devices", "--num-nodes", "--redo"))

    def test_missing_input_is_one_error_line(self, tmp_path, capsys, torch_threads_kept):
        code = batch_main([str(tmp_path / "none.mp4"), "-o", str(tmp_path / "out"), "--quiet"])
        err = capsys.readouterr().err
        assert code == 2 and "stn-stab: error:" in err and "none.mp4" in err


class TestConfig:
    def test_the_shipped_config_parses(self, tmp_path):
        from stn_stab.batch import make_cli, writer_of

        config = os.path.join(os.path.dirname(__file__), "..", "..", "configs", "batch.yaml")
        cli = make_cli(["--config", config, "--data.inputs", json.dumps([str(tmp_path)]),
                        "--data.output_dir", str(tmp_path / "out"), "--model.torch_threads", "1"])
        assert isinstance(cli.model, bs.BatchStabilizeModule) and cli.model.torch_threads == 1
        assert isinstance(cli.datamodule, bs.VideoFilesDataModule)
        assert cli.datamodule.manifest == str(tmp_path / "out" / "manifest.jsonl")
        assert writer_of(cli).manifest is None  # the data module's
        assert cli.trainer.logger is None and cli.trainer.world_size == 1


class TestResume:
    def test_a_rerun_after_a_partial_manifest_does_only_the_rest(self, six_clips, garbage_mp4, tmp_path,
                                                                 monkeypatch, torch_threads_kept):
        """A killed run's part file says two clips are done: the re-run (one process) stabilises only the
        others, records the broken file as failed, and merges everything into the manifest."""
        from stn_stab.batch import exit_code, main, writer_of

        clips = sorted(os.path.join(six_clips, f) for f in os.listdir(six_clips))[:3]
        out = tmp_path / "out"
        out.mkdir()
        manifest = str(out / "manifest.jsonl")
        done = {}
        for clip in clips[:2]:  # what a killed run left: outputs and the rows of its part file
            output = out / os.path.basename(clip)
            output.write_bytes(b"finished before")
            bs.append_row(bs.part_path(manifest, 0), row(clip, output=str(output)))
            done[str(output)] = os.stat(output).st_mtime_ns
        with open(bs.part_path(manifest, 0), "a") as handle:
            handle.write('{"input": "' + clips[2] + '", "status": "do')  # cut mid-row by the kill
        calls = []
        real = bs.stabilize_one
        monkeypatch.setattr(bs, "stabilize_one", lambda i, o, opts: calls.append(i) or real(i, o, opts))

        cli = main(["--data.inputs", json.dumps(clips + [garbage_mp4]), "--data.output_dir", str(out),
                    "--model.method", "translation-filter", "--trainer.accelerator", "cpu",
                    "--trainer.enable_progress_bar", "false"])

        assert sorted(calls) == sorted([clips[2], garbage_mp4])
        assert all(os.stat(path).st_mtime_ns == mtime for path, mtime in done.items())
        rows = {r["input"]: r for r in bs.read_rows(manifest)}
        assert rows == {r["input"]: r for r in writer_of(cli).merged}
        assert [rows[c]["status"] for c in clips] == [bs.DONE] * 3
        assert rows[clips[2]]["frames"] == 12  # clip2: 8 + 2 * 2 frames
        assert rows[garbage_mp4]["status"] == bs.FAILED and "not a video" in rows[garbage_mp4]["error"]
        assert exit_code(cli) == 2
        assert sorted(os.listdir(out)) == sorted(["manifest.jsonl"] + [os.path.basename(c) for c in clips])


# ----------------------------------------------------------------------------------------------------------------
# subprocesses: DDP, and a kill


def run_batch(helpers, inputs, out, *extra, timeout=TIMEOUT_S) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "stn_stab", "batch", *inputs, "-o", str(out), *METHOD, "--torch-threads", "1",
           "--quiet", *extra]
    return subprocess.run(cmd, env=helpers.subprocess_env(), capture_output=True, text=True, timeout=timeout)


def comparable(manifest: str, out_dir: str) -> list:
    """The manifest's rows without their times, outputs relative to ``out_dir``."""
    rows = []
    for r in bs.read_rows(manifest):
        r = dict(r, output=os.path.relpath(r["output"], out_dir))
        del r["seconds"]
        rows.append(r)
    return rows


@pytest.mark.slow
class TestDistributed:
    def test_two_processes_give_the_same_files_and_manifest(self, six_clips, tmp_path, helpers):
        one, two = tmp_path / "one", tmp_path / "two"
        first = run_batch(helpers, [six_clips], one)
        assert first.returncode == 0, first.stderr
        second = run_batch(helpers, [six_clips], two, "--devices", "2", "--accelerator", "cpu")
        assert second.returncode == 0, second.stderr
        assert "distributed_backend=gloo" in second.stdout + second.stderr
        names = sorted(f for f in os.listdir(one) if f.endswith(".mp4"))
        assert len(names) == 6 and names == sorted(f for f in os.listdir(two) if f.endswith(".mp4"))
        for name in names:
            assert helpers.sha256(str(one / name)) == helpers.sha256(str(two / name)), name
        rows = comparable(str(one / "manifest.jsonl"), str(one))
        assert len(rows) == 6 and all(r["status"] == bs.DONE for r in rows)
        assert rows == comparable(str(two / "manifest.jsonl"), str(two))
        assert sorted(os.listdir(two)) == names + ["manifest.jsonl"]  # no part or temporary file left


@pytest.mark.slow
class TestKill:
    def test_a_killed_run_resumes_without_redoing(self, six_clips, tmp_path, helpers):
        out = tmp_path / "out"
        manifest = str(out / "manifest.jsonl")
        cmd = [sys.executable, "-m", "stn_stab", "batch", six_clips, "-o", str(out), *METHOD, "--torch-threads", "1",
               "--quiet"]
        proc = subprocess.Popen(cmd, env=helpers.subprocess_env(), stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            deadline = time.monotonic() + TIMEOUT_S
            while len(bs.read_rows(bs.part_path(manifest, 0))) < 2:  # two files done (or failed: checked below)
                assert proc.poll() is None, "the run ended before it was killed"
                assert time.monotonic() < deadline, "no two files done in time"
                time.sleep(0.05)
        finally:
            os.killpg(proc.pid, signal.SIGKILL)  # the run and its decoding children, started here
            proc.wait()
        killed_rows = {r["input"]: r for r in bs.read_rows(bs.part_path(manifest, 0))}
        assert 2 <= len(killed_rows) < 6 and not os.path.exists(manifest)
        assert all(r["status"] == bs.DONE for r in killed_rows.values()), killed_rows
        mtimes = {r["output"]: os.stat(r["output"]).st_mtime_ns for r in killed_rows.values()}

        rerun = run_batch(helpers, [six_clips], out)
        assert rerun.returncode == 0, rerun.stderr
        rows = {r["input"]: r for r in bs.read_rows(manifest)}
        assert len(rows) == 6 and all(r["status"] == bs.DONE for r in rows.values())
        for name, killed in killed_rows.items():
            assert rows[name] == killed  # the same row: not stabilised again
        assert all(os.stat(path).st_mtime_ns == mtime for path, mtime in mtimes.items())
        assert helpers.temporary_files(str(out)) == [] and bs.part_paths(manifest) == []
