import json
import os

import av
import cv2
import numpy as np
import pytest
import torch
from kornia.geometry.transform import warp_perspective

from stn_stab.data.dataset import (
    PARAMS_COLUMNS,
    DatasetError,
    DatasetVideo,
    VideoParams,
    border_free_crop_ratio,
    crop_is_border_free,
    derive_generator,
    load_dataset,
    make_dataset,
    read_params,
    unstable_motion,
    write_params,
)
from stn_stab.data.jitter import random_shake_path, shake_to_homography
from stn_stab.data.procedural import render_scene_video, render_scene_video_stream
from stn_stab.data.synthetic_video import crop_window
from stn_stab.io.errors import NotAVideoError, TooFewFramesError, VideoNotFoundError

W, H, T = 96, 72, 12


def bright_texture(height: int, width: int, seed: int) -> np.ndarray:
    """``(H, W, 3)`` uint8 smooth colour texture in about [0.35, 1] (no pixel near black)."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.random((height, width, 3)).astype(np.float32), (0, 0), 2.0)
    noise = (noise - noise.min()) / (noise.max() - noise.min())
    return np.round(255.0 * (0.35 + 0.65 * noise)).astype(np.uint8)


def encode(path: str, frames: np.ndarray, fps: int = 25) -> str:
    """Write ``(T, H, W, 3)`` uint8 frames with plain PyAV (not the code under test)."""
    with av.open(path, "w") as container:
        stream = container.add_stream("libx264", rate=fps, options={"crf": "0", "preset": "ultrafast"})
        stream.width, stream.height, stream.pix_fmt = frames.shape[2], frames.shape[1], "yuv444p"
        for image in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode(None):
            container.mux(packet)
    return path


def decode(path: str) -> np.ndarray:
    """``(T, H, W, 3)`` float64 frames in [0, 1], with plain PyAV."""
    with av.open(path) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    return np.stack(frames).astype(np.float64) / 255.0


def warp(image: np.ndarray, dst_homo_src: np.ndarray) -> np.ndarray:
    """OpenCV reference warp: ``out(x) = image(dst_homo_src^-1 x)``, NaN outside."""
    h, w = image.shape[:2]
    return cv2.warpPerspective(image, dst_homo_src, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                               borderValue=(np.nan, np.nan, np.nan))


def luma(image: np.ndarray) -> np.ndarray:
    # the 4:2:0 encoding blurs chroma, so geometry is checked on luma
    return image @ np.array([0.299, 0.587, 0.114])


def interior_mse(a: np.ndarray, b: np.ndarray, border: int = 4) -> float:
    diff = (luma(a) - luma(b))[border:-border, border:-border]
    return float(np.nanmean(diff ** 2))


@pytest.fixture(scope="module")
def procedural_dataset(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("proc") / "ds")
    videos = make_dataset(out, procedural=3, procedural_frames=T, procedural_size=(W, H), procedural_objects=0,
                          seed=7)
    return out, videos


@pytest.fixture(scope="module")
def static_source(tmp_path_factory):
    frame = bright_texture(H, W, 3)
    return encode(str(tmp_path_factory.mktemp("src") / "still.mp4"), np.repeat(frame[None], T, 0))


@pytest.fixture(scope="module")
def static_dataset(tmp_path_factory, static_source):
    out = str(tmp_path_factory.mktemp("static") / "ds")
    videos = make_dataset(out, [static_source], static=True, categories=["still"], seed=3, max_shift_frac=0.04)
    return out, videos


class TestMakeDatasetLayout:
    def test_files_and_manifest(self, procedural_dataset):
        out, videos = procedural_dataset
        assert [v.id for v in videos] == ["00000", "00001", "00002"]
        assert [v.category for v in videos] == ["procedural-pan", "procedural-pan", "procedural-static"]
        assert sorted(os.listdir(out)) == ["00000", "00001", "00002", "manifest.json"]
        for v in videos:
            assert sorted(os.listdir(v.directory)) == ["GT.mp4", "params.csv", "unstable.mp4"]
            gt, unstable = decode(v.ground_truth_path), decode(v.unstable_path)
            assert gt.shape == unstable.shape == (T, v.height, v.width, 3)
            assert v.width % 2 == 0 and v.height % 2 == 0 and v.width < W and v.height < H
            assert v.fps == 30.0 and v.num_frames == T and v.source.startswith("procedural:")
        with open(os.path.join(out, "manifest.json")) as fh:
            manifest = json.load(fh)
        assert manifest["format"] == "stn_stab-dataset" and manifest["version"] == 1 and manifest["seed"] == 7
        assert manifest["categories"] == {"procedural-pan": 2, "procedural-static": 1}
        entry = manifest["videos"][0]
        top, left, h, w = entry["crop"]
        assert (top, left, h, w) == crop_window(H, W, entry["crop_ratio"])
        assert (h, w) == (videos[0].height, videos[0].width)
        assert entry["stable_motion_known"] is True
        assert manifest["settings"]["shake"]["max_angle_deg"] == 1.0 and manifest["settings"]["codec"]["crf"] == 0
        assert set(manifest["columns"]) >= {"frame", "h11..h33", "m11..m33"}
        assert load_dataset(out) == videos

    def test_shaky_homo_stable_maps_gt_to_unstable(self, procedural_dataset):
        _, videos = procedural_dataset
        for v in videos:
            params = read_params(v)
            gt, unstable = decode(v.ground_truth_path), decode(v.unstable_path)
            for t in (0, T // 2, T - 1):
                rendered = warp(gt[t], params.shaky_homo_stable[t].numpy())
                assert interior_mse(rendered, unstable[t]) < 2e-4  # sharp dead-leaves edges, resampled twice
                assert interior_mse(gt[t], unstable[t]) > 10 * interior_mse(rendered, unstable[t])

    def test_procedural_pan_motion_matches_frames(self, procedural_dataset):
        _, videos = procedural_dataset
        for v in videos[:2]:
            params = read_params(v)
            unstable = decode(v.unstable_path)
            s = params.shaky_homo_stable
            first_homo_last = torch.linalg.multi_dot(list(params.prev_homo_cur)).numpy()
            shake_only = (s[0] @ torch.linalg.inv(s[-1])).numpy()  # the motion without the camera's pan and zoom
            for t in (0, T // 2):
                predicted = warp(unstable[t + 1], params.prev_homo_cur[t].numpy())
                assert interior_mse(predicted, unstable[t]) < 2e-4
                assert interior_mse(unstable[t + 1], unstable[t]) > 4 * interior_mse(predicted, unstable[t])
            error = interior_mse(warp(unstable[-1], first_homo_last), unstable[0])
            assert error < 3e-4 and 3 * error < interior_mse(warp(unstable[-1], shake_only), unstable[0])

    def test_procedural_static_motion_is_shake_only(self, procedural_dataset):
        params = read_params(procedural_dataset[1][2])
        s = params.shaky_homo_stable
        expected = s[:-1] @ torch.linalg.inv(s[1:])
        torch.testing.assert_close(params.prev_homo_cur, expected / expected[:, 2:3, 2:3])


class TestStaticSource:
    def test_prev_homo_cur_matches_frames(self, static_dataset):
        _, (video,) = static_dataset
        assert video.category == "still" and video.source.endswith("still.mp4")
        params = read_params(video)
        assert params.prev_homo_cur is not None and params.prev_homo_cur.shape == (T - 1, 3, 3)
        unstable = decode(video.unstable_path)
        for t in range(T - 1):
            predicted = warp(unstable[t + 1], params.prev_homo_cur[t].numpy())
            assert interior_mse(predicted, unstable[t]) < 2e-4
            assert interior_mse(unstable[t + 1], unstable[t]) > 10 * interior_mse(predicted, unstable[t])

    def test_no_black_border(self, static_dataset):
        _, (video,) = static_dataset
        unstable = decode(video.unstable_path)
        edges = np.concatenate([unstable[:, 0], unstable[:, -1], unstable[:, :, 0], unstable[:, :, -1]], axis=1)
        assert edges.min() > 0.25  # the source is >= 0.35 everywhere; a border would be ~0

    def test_gt_is_cropped_source(self, static_dataset, static_source):
        _, (video,) = static_dataset
        source = luma(decode(static_source))
        with open(os.path.join(video.directory, "..", "manifest.json")) as fh:
            top, left, h, w = json.load(fh)["videos"][0]["crop"]
        assert top > 0 and left > 0
        gt = luma(decode(video.ground_truth_path))
        error = np.abs(gt - source[:, top:top + h, left:left + w]).mean()
        assert error < 0.01 and 2 * error < np.abs(gt - source[:, top + 1:top + 1 + h, left:left + w]).mean()

    def test_real_video_motion_unknown(self, tmp_path, static_source):
        (video,) = make_dataset(str(tmp_path / "ds"), [static_source], max_frames=4)
        assert video.category == "real" and video.num_frames == 4
        params = read_params(video)
        assert params.prev_homo_cur is None and params.shake.shape == (4, 4)
        with open(video.params_path) as fh:
            rows = [line.rstrip("\n").split(",") for line in fh][1:]
        assert all(cell == "" for row in rows for cell in row[-9:])


class TestReproducible:
    def test_same_seed_same_dataset(self, tmp_path, static_source):
        kwargs = dict(stable=[static_source], seed=11, max_frames=5, procedural=1, procedural_frames=4,
                      procedural_size=(48, 40))
        first = make_dataset(str(tmp_path / "a"), **kwargs)
        second = make_dataset(str(tmp_path / "b"), **kwargs)
        other = make_dataset(str(tmp_path / "c"), **dict(kwargs, seed=12))
        for a, b, c in zip(first, second, other, strict=True):
            with open(a.params_path) as fa, open(b.params_path) as fb, open(c.params_path) as fc:
                text_a, text_b, text_c = fa.read(), fb.read(), fc.read()
            assert text_a == text_b and text_a != text_c
            np.testing.assert_array_equal(decode(a.unstable_path), decode(b.unstable_path))
            np.testing.assert_array_equal(decode(a.ground_truth_path), decode(b.ground_truth_path))

    def test_derive_generator_streams_differ(self):
        draws = {tuple(torch.rand(3, generator=derive_generator(0, i, s)).tolist()) for i in range(3) for s in range(3)}
        assert len(draws) == 9
        assert torch.equal(torch.rand(3, generator=derive_generator(5, 1, 0)),
                           torch.rand(3, generator=derive_generator(5, 1, 0)))


class TestMakeDatasetErrors:
    def test_non_empty_out_dir(self, tmp_path):
        (tmp_path / "x.txt").write_text("keep")
        with pytest.raises(DatasetError, match="not empty"):
            make_dataset(str(tmp_path), procedural=1, procedural_frames=3, procedural_size=(32, 32))
        assert os.listdir(tmp_path) == ["x.txt"]

    def test_bad_inputs_leave_nothing(self, tmp_path):
        out = str(tmp_path / "ds")
        with pytest.raises(VideoNotFoundError):
            make_dataset(out, [str(tmp_path / "missing.mp4")])
        (tmp_path / "junk.mp4").write_bytes(b"not a video at all" * 20)
        with pytest.raises(NotAVideoError):
            make_dataset(out, [str(tmp_path / "junk.mp4")])
        one = encode(str(tmp_path / "one.mp4"), bright_texture(32, 32, 0)[None])
        with pytest.raises(TooFewFramesError):
            make_dataset(out, [one])
        assert not os.path.exists(out)

    def test_failure_mid_way_removes_everything(self, tmp_path, monkeypatch):
        import stn_stab.data.dataset as dataset

        calls = []
        real_render = dataset._render

        def failing_render(plan, *args):
            calls.append(plan.index)
            if plan.index == 1:
                raise RuntimeError("boom")
            return real_render(plan, *args)

        monkeypatch.setattr(dataset, "_render", failing_render)
        out = str(tmp_path / "ds")
        with pytest.raises(RuntimeError, match="boom"):
            make_dataset(out, procedural=2, procedural_frames=3, procedural_size=(32, 32))
        assert calls == [0, 1] and not os.path.exists(out)

    def test_bad_arguments(self, tmp_path):
        out = str(tmp_path / "ds")
        with pytest.raises(DatasetError, match="nothing to do"):
            make_dataset(out, procedural=0)
        with pytest.raises(DatasetError, match="ewma_alpha"):
            make_dataset(out, ewma_alpha=0.0)
        with pytest.raises(DatasetError, match="crf"):
            make_dataset(out, crf=60)
        with pytest.raises(DatasetError, match="too strong"):
            make_dataset(out, procedural=1, procedural_frames=8, procedural_size=(32, 32), max_shift_frac=2.0,
                         ewma_alpha=1.0)
        with pytest.raises(DatasetError, match="black borders"):
            make_dataset(out, procedural=1, procedural_frames=3, procedural_size=(32, 32), crop_ratio=0.0)
        assert not os.path.exists(out)

    def test_forced_crop(self, tmp_path):
        (video,) = make_dataset(str(tmp_path / "ds"), procedural=1, procedural_frames=3, procedural_size=(64, 48),
                                crop_ratio=0.25)
        assert (video.height, video.width) == crop_window(48, 64, 0.25)[2:]


class TestPool:
    def test_pool_rows_are_used(self, tmp_path):
        shakes = torch.tensor([[0.01, 0.005, 0.02, -0.01], [-0.01, -0.004, -0.015, 0.02]], dtype=torch.float64)
        matrices = shake_to_homography(shakes, 100, 200)[:, :2].tolist()
        pool = tmp_path / "pool.json"
        pool.write_text(json.dumps({"width": 200, "height": 100, "matrices": matrices}))
        out = str(tmp_path / "ds")
        (video,) = make_dataset(out, procedural=1, procedural_frames=6, procedural_size=(48, 40), pool=str(pool),
                                ewma_alpha=1.0)
        params = read_params(video)
        distance = (params.shake[:, None] - shakes[None]).abs().amax(-1).amin(-1)
        assert float(distance.max()) < 1e-9
        with open(os.path.join(out, "manifest.json")) as fh:
            settings = json.load(fh)["settings"]["shake"]
        assert settings["source"] == "pool" and settings["count"] == 2 and len(settings["md5"]) == 32


class TestBorderFreeCrop:
    def test_identity_needs_no_crop(self):
        identity = torch.eye(3, dtype=torch.float64)[None].repeat(4, 1, 1)
        assert border_free_crop_ratio(identity, 40, 60, margin_px=0.0) == 0.0
        assert crop_window(40, 60, border_free_crop_ratio(identity, 40, 60, margin_px=1.0)) == (1, 1, 38, 58)

    def test_translation_closed_form(self):
        # a shift of d px to the right needs the left crop edge at >= d + margin: 2 * (d + margin) of the width
        shift = torch.eye(3, dtype=torch.float64)[None].clone()
        shift[0, 0, 2] = 5.0
        ratio = border_free_crop_ratio(shift, 100, 200, margin_px=1.0)
        top, left, h, w = crop_window(100, 200, ratio)
        assert left >= 6 and crop_window(100, 200, ratio - 1e-5)[1] < 6
        assert abs(ratio - 12.0 / 200.0) < 2.0 / 200.0

    def test_minimal_and_monotone(self):
        shake = random_shake_path(20, torch.Generator().manual_seed(4), dtype=torch.float64)
        homo = shake_to_homography(shake, 72, 96)
        ratio = border_free_crop_ratio(homo, 72, 96)
        assert 0.0 < ratio < 0.3
        assert crop_is_border_free(homo, 72, 96, ratio)
        assert not crop_is_border_free(homo, 72, 96, ratio - 1e-5)
        assert all(crop_is_border_free(homo, 72, 96, r) for r in (ratio + 0.01, ratio + 0.1, 0.8))

    def test_against_rendered_mask(self):
        shake = random_shake_path(8, torch.Generator().manual_seed(9), max_angle_deg=3.0, dtype=torch.float64)
        homo = shake_to_homography(shake, 60, 80)
        ones = torch.ones(8, 1, 60, 80, dtype=torch.float64)
        coverage = warp_perspective(ones, homo, (60, 80), mode="bilinear", padding_mode="zeros", align_corners=True)
        for ratio in np.linspace(0.0, 0.4, 41):
            top, left, h, w = crop_window(60, 80, float(ratio))
            window_min = float(coverage[..., top:top + h, left:left + w].min())
            if crop_is_border_free(homo, 60, 80, float(ratio), margin_px=0.0):
                assert window_min > 1 - 1e-6
            else:
                assert window_min < 1 - 1e-6

    def test_too_strong(self):
        homo = torch.eye(3, dtype=torch.float64)[None].clone()
        homo[0, 0, 2] = 70.0
        with pytest.raises(ValueError, match="too strong"):
            border_free_crop_ratio(homo, 50, 100)


class TestUnstableMotion:
    def test_points(self):
        gen = torch.Generator().manual_seed(0)
        s = shake_to_homography(random_shake_path(5, gen, dtype=torch.float64), 40, 50)
        g = shake_to_homography(random_shake_path(4, gen, dtype=torch.float64), 40, 50)
        m = unstable_motion(s, g)
        point_stable_next = torch.tensor([7.0, 11.0, 1.0], dtype=torch.float64)
        for t in range(4):
            # a stable point of frame t+1 seen in unstable t+1, and in unstable t through the stable motion
            unstable_next = s[t + 1] @ point_stable_next
            unstable_now = s[t] @ g[t] @ point_stable_next
            mapped = m[t] @ unstable_next
            torch.testing.assert_close(mapped[:2] / mapped[2], unstable_now[:2] / unstable_now[2])

    def test_shape_error(self):
        with pytest.raises(ValueError, match="4 matrices"):
            unstable_motion(torch.eye(3).repeat(5, 1, 1), torch.eye(3).repeat(5, 1, 1))


def _video(path: str, num_frames: int) -> DatasetVideo:
    return DatasetVideo("00000", os.path.dirname(path), "", "", path, "real", "x", num_frames, 30.0, 8, 8)


class TestReadParams:
    def test_round_trip_exact(self, tmp_path):
        gen = torch.Generator().manual_seed(1)
        shake = random_shake_path(6, gen, dtype=torch.float64)
        homo = shake_to_homography(shake, 30, 40)
        motion = homo[:-1] @ torch.linalg.inv(homo[1:])
        path = str(tmp_path / "params.csv")
        write_params(path, shake, homo, motion)
        params = read_params(_video(path, 6))
        assert isinstance(params, VideoParams) and params.shake.dtype == torch.float64
        assert torch.equal(params.shake, shake) and torch.equal(params.shaky_homo_stable, homo)
        assert torch.equal(params.prev_homo_cur, motion)
        with open(path) as fh:
            lines = fh.read().splitlines()
        assert lines[0] == ",".join(PARAMS_COLUMNS) and len(lines) == 7
        assert lines[1].split(",")[-9:] == [""] * 9 and lines[2].split(",")[-9:] != [""] * 9

    def test_unknown_motion_is_none(self, tmp_path):
        shake = torch.zeros(3, 4, dtype=torch.float64)
        path = str(tmp_path / "params.csv")
        write_params(path, shake, torch.eye(3, dtype=torch.float64).repeat(3, 1, 1), None)
        assert read_params(_video(path, 3)).prev_homo_cur is None

    @pytest.mark.parametrize("edit, match", [
        (lambda rows: [["frame", "x"]] + rows[1:], "header"),
        (lambda rows: rows[:-1], "rows"),
        (lambda rows: rows[:2] + [rows[2][:-1] + [""]] + rows[3:], "partly empty"),
        (lambda rows: rows[:2] + [rows[2][:-9] + [""] * 9] + rows[3:], "every frame"),
        (lambda rows: rows[:1] + [["5"] + rows[1][1:]] + rows[2:], "frame must be 0"),
        (lambda rows: rows[:1] + [rows[1][:3] + ["abc"] + rows[1][4:]] + rows[2:], "non-numeric"),
        (lambda rows: rows[:1] + [rows[1][:-9] + ["1"] * 9] + rows[2:], "frame 0 must be empty"),
    ])
    def test_invalid(self, tmp_path, edit, match):
        homo = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1)
        path = str(tmp_path / "params.csv")
        write_params(path, torch.zeros(3, 4, dtype=torch.float64), homo, homo[:2])
        with open(path) as fh:
            rows = [line.split(",") for line in fh.read().splitlines()]
        with open(path, "w") as fh:
            fh.write("\n".join(",".join(row) for row in edit(rows)) + "\n")
        with pytest.raises(ValueError, match=match):
            read_params(_video(path, 3))

    def test_missing(self, tmp_path):
        with pytest.raises(FileNotFoundError):
            read_params(_video(str(tmp_path / "nope.csv"), 3))


class TestLoadDataset:
    def _write(self, folder, manifest):
        os.makedirs(folder, exist_ok=True)
        with open(os.path.join(folder, "manifest.json"), "w") as fh:
            fh.write(manifest if isinstance(manifest, str) else json.dumps(manifest))

    def _valid(self, folder):
        os.makedirs(os.path.join(folder, "00000"), exist_ok=True)
        for name in ("GT.mp4", "unstable.mp4", "params.csv"):
            open(os.path.join(folder, "00000", name), "w").close()
        return {"format": "stn_stab-dataset", "version": 1, "seed": 0, "settings": {}, "columns": {},
                "videos": [{"id": "00000", "category": "real", "source": "a.mp4", "num_frames": 5, "fps": 25,
                            "width": 8, "height": 6, "crop": [0, 0, 6, 8], "stable_motion_known": False}]}

    def test_valid(self, tmp_path):
        folder = str(tmp_path / "ds")
        self._write(folder, self._valid(folder))
        (video,) = load_dataset(folder)
        assert video.id == "00000" and video.fps == 25.0 and isinstance(video.fps, float)
        assert video.unstable_path == os.path.join(os.path.abspath(folder), "00000", "unstable.mp4")
        assert (video.num_frames, video.width, video.height, video.category) == (5, 8, 6, "real")

    def test_missing(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="not found"):
            load_dataset(str(tmp_path / "none"))
        with pytest.raises(FileNotFoundError, match="manifest"):
            load_dataset(str(tmp_path))
        folder = str(tmp_path / "ds")
        manifest = self._valid(folder)
        os.remove(os.path.join(folder, "00000", "params.csv"))
        self._write(folder, manifest)
        with pytest.raises(FileNotFoundError, match="params.csv"):
            load_dataset(folder)

    @pytest.mark.parametrize("change, match", [
        (lambda m: "{not json", "JSON"),
        (lambda m: [1, 2], "manifest"),
        (lambda m: dict(m, format="other"), "manifest"),
        (lambda m: dict(m, version=2), "version"),
        (lambda m: dict(m, videos={}), "list"),
        (lambda m: dict(m, videos=[{k: v for k, v in m["videos"][0].items() if k != "fps"}]), "fps"),
        (lambda m: dict(m, videos=[dict(m["videos"][0], num_frames="5")]), "num_frames"),
        (lambda m: dict(m, videos=[dict(m["videos"][0], num_frames=True)]), "num_frames"),
        (lambda m: dict(m, videos=[dict(m["videos"][0], id="0")]), "five digits"),
        (lambda m: dict(m, videos=[m["videos"][0], m["videos"][0]]), "duplicate"),
        (lambda m: dict(m, videos=[dict(m["videos"][0], width=0)]), "positive"),
    ])
    def test_invalid(self, tmp_path, change, match):
        folder = str(tmp_path / "ds")
        self._write(folder, change(self._valid(folder)))
        with pytest.raises(ValueError, match=match):
            load_dataset(folder)



class TestRenderSceneVideoStream:
    # stn_stab.data.procedural.render_scene_video_stream, which make_dataset relies on for the pans' motion
    # (kept here because tests/data/test_procedural.py belongs to another engineer)
    def test_equals_render_scene_video(self):
        kwargs = dict(pan_px_per_frame=(1.5, -0.7), num_objects=1)
        expected = render_scene_video(9, 30, 40, torch.Generator().manual_seed(2), **kwargs)
        stream = render_scene_video_stream(9, 30, 40, torch.Generator().manual_seed(2), chunk_size=4, **kwargs)
        chunks = list(stream.frames)
        assert [c.shape[0] for c in chunks] == [4, 4, 1]
        torch.testing.assert_close(torch.cat(chunks), expected, rtol=0, atol=0)
        assert stream.frame_homo_canvas.shape == (9, 3, 3) and stream.prev_homo_cur.shape == (8, 3, 3)
        with pytest.raises(ValueError, match="chunk_size"):
            render_scene_video_stream(2, 16, 16, torch.Generator(), chunk_size=0)

    def test_motion_matches_frames(self):
        stream = render_scene_video_stream(6, 60, 80, torch.Generator().manual_seed(5), pan_px_per_frame=(2.0, 1.0),
                                           zoom_amplitude=0.05, zoom_period_frames=10.0, num_objects=0)
        frames = torch.cat(list(stream.frames)).permute(0, 2, 3, 1).double().numpy()
        for t in range(5):
            predicted = warp(frames[t + 1], stream.prev_homo_cur[t].numpy())
            assert interior_mse(predicted, frames[t]) < 0.1 * interior_mse(frames[t + 1], frames[t])
