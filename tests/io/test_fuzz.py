"""Seeded fuzzing of ``stn-stab stabilize``: damaged, odd and wrong inputs, run through the command line.

Each case is a file made from small valid clips (64x48, about 12 frames) by one seeded mutation: byte flips,
truncations, swapped MP4 boxes, wrong extensions, huge declared sizes; or a degenerate input: 0, 1 or 2 frames,
audio only, an image. Every run must keep these invariants:

- exit code 0 or 2 only, never a traceback (nor "Exception ignored") on stderr, never a hang;
- nothing left behind: the output folder holds exactly the output after exit 0, nothing after exit 2;
- the input unchanged (byte for byte);
- exit 0 only with every decodable frame present: the output holds at least the frames that FFmpeg decodes
  from the input (skipping the packets that fail, as ffmpeg does), less the damaged packets the run reported
  skipping;
- no refusal of a file FFmpeg decodes: exit 2 only where FFmpeg decodes fewer than 2 frames;
- no silent truncation: an output with fewer frames than the clip the case was made from comes with a warning
  (the video ended early, or damaged packets were skipped).

The default run (about 30 cases) runs them in one ``python`` process that calls the command line's ``main`` for
each (one torch import instead of 30); ``-m slow`` runs many more seeds, each as its own ``python -m stn_stab``
process. No hypothesis needed: the mutations are drawn from :class:`random.Random` seeded per case, so a
failure names its seed and replays exactly.
"""

import hashlib
import json
import os
import random
import struct
import subprocess
import sys
from dataclasses import dataclass
from typing import Callable, Dict, List, Optional

import av
import numpy as np
import pytest

CASE_TIMEOUT_S = 120  # one case, however slow the machine: a hang, not slowness, is what this catches
BASE_FRAMES = 12
# the cases first (a damaged packet mid-stream, a Matroska block header, non-UTF-8 tags), then random ones
FAST_KINDS = (["garble_packet"] * 2 + ["mkv_block_id", "latin1_title", "ftyp_brand"] + ["flip"] * 5
              + ["flip_header"] * 2 + ["truncate"] * 4 + ["swap_boxes"] * 2 + ["huge_size"] * 2
              + ["wrong_extension"] * 2 + ["frames_0", "frames_1", "frames_2", "audio_only", "image_png",
                                           "image_jpg", "flip_audio"])
SLOW_CASES = int(os.environ.get("STN_FUZZ_CASES", "200"))  # per slow test; the variable sets another count

# The driver: for each case, FFmpeg's own count of decodable frames (lenient: failing packets skipped, as ffmpeg
# does), then the command line on it, its stderr captured; a watchdog ends the process on a hang.
_DRIVER = r"""
import contextlib, faulthandler, io, json, os, sys, threading, traceback
import av, av.error

def decodable_frames(path):
    try:
        container = av.open(path, metadata_errors="replace")
    except Exception:
        return 0
    with container:
        streams = [s for s in container.streams.video
                   if not s.disposition & av.stream.Disposition.attached_pic]
        if not streams:
            return 0
        count = 0
        packets = container.demux(streams[0])
        while True:
            try:
                packet = next(packets)
            except StopIteration:
                return count
            except av.error.FFmpegError:
                return count
            try:
                count += len(packet.decode())
            except av.error.FFmpegError:
                continue

def run_case(case):
    frames = decodable_frames(case["input"])
    from stn_stab.__main__ import main
    err = io.StringIO()
    code = None
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(case["argv"])
        except SystemExit as stop:
            code = stop.code
        except BaseException:
            err.write("Traceback (uncaught, from the driver)\n" + traceback.format_exc())
            code = -1
    return {"code": code, "stderr": err.getvalue(), "reference_frames": frames}

import torch
torch.set_num_threads(1)  # tiny clips: threads only compete (the machine may be shared)
results = []
for case in json.load(sys.stdin):
    timer = threading.Timer(case["timeout"], lambda: (faulthandler.dump_traceback(), os._exit(3)))
    timer.start()
    try:
        results.append(run_case(case))
    finally:
        timer.cancel()
print(json.dumps(results))
"""


@dataclass
class Case:
    seed: int
    kind: str
    input: str
    output: str
    source_frames: Optional[int]  # frames of the valid clip it was made from (None: not made from one)


# --- valid clips to start from ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bases(tmp_path_factory, helpers) -> Dict[str, bytes]:
    """The bytes of small valid clips, by name (an extension at the end)."""
    folder = tmp_path_factory.mktemp("fuzz_bases")
    frames = helpers.moving_square(BASE_FRAMES)
    audio = dict(codec="aac", rate=22050, layout="mono", seconds=0.5)
    made = {
        "mp4": helpers.encode_video(str(folder / "b.mp4"), frames, options={"g": "4"}, audio=audio),
        "faststart.mp4": helpers.encode_video(str(folder / "f.mp4"), frames, options={"g": "4"},
                                              container_options={"movflags": "faststart"}),
        "mkv": helpers.encode_video(str(folder / "b.mkv"), frames, options={"g": "4"}, audio=audio),
        "mov": helpers.encode_video(str(folder / "b.mov"), frames, options={"g": "4"}),
    }
    for count in (1, 2):
        made[f"frames_{count}.mp4"] = helpers.encode_video(str(folder / f"n{count}.mp4"), frames[:count])
    zero = str(folder / "zero.mkv")
    with av.open(zero, "w") as out:  # a video stream without a packet, next to a little audio
        stream = out.add_stream("libx264", rate=25)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        sound = out.add_stream("aac", rate=22050, layout="mono")
        samples = (0.3 * np.sin(np.arange(4096) / 5.0)).astype(np.float32)[None]
        frame = av.AudioFrame.from_ndarray(samples, format="fltp", layout="mono")
        frame.sample_rate, frame.pts = 22050, 0
        for packet in list(sound.encode(frame)) + list(sound.encode(None)):
            out.mux(packet)
    titled = str(folder / "titled.mp4")
    with av.open(titled, "w") as out:  # a title tag, to be made Latin-1 (not UTF-8) by a case
        out.metadata["title"] = "Zzzzzzz"
        stream = out.add_stream("libx264", rate=25, options={"g": "4"})
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        for image in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")):
                out.mux(packet)
        for packet in stream.encode(None):
            out.mux(packet)
    data = {name: open(clip.path, "rb").read() for name, clip in made.items()}
    data["titled.mp4"] = open(titled, "rb").read()
    data["frames_0.mkv"] = open(zero, "rb").read()
    data["audio.m4a"] = open(helpers.encode_audio_only(str(folder / "a.m4a")), "rb").read()
    import cv2

    image = frames[0][..., ::-1].copy()
    for ext in ("png", "jpg"):
        ok, encoded = cv2.imencode(f".{ext}", image)
        assert ok
        data[f"image.{ext}"] = encoded.tobytes()
    return data


# --- the mutations ------------------------------------------------------------------------------------------


def _mp4_boxes(data: bytes, start: int = 0, end: Optional[int] = None):
    """(offset, size, type) of the boxes in ``data[start:end]`` (stops at the first implausible one)."""
    end = len(data) if end is None else end
    boxes, pos = [], start
    while pos + 8 <= end:
        size, kind = struct.unpack(">I4s", data[pos:pos + 8])
        if size == 1 and pos + 16 <= end:
            size = struct.unpack(">Q", data[pos + 8:pos + 16])[0]
        if size < 8 or pos + size > end:
            break
        boxes.append((pos, size, kind))
        pos += size
    return boxes


def _flip(rng: random.Random, data: bytes, region: Optional[int] = None) -> bytes:
    out = bytearray(data)
    span = min(len(out), region) if region else len(out)
    for _ in range(rng.randint(1, 8)):
        out[rng.randrange(span)] ^= 1 << rng.randrange(8)
    return bytes(out)


def _swap_boxes(rng: random.Random, data: bytes) -> bytes:
    boxes = _mp4_boxes(data)
    moov = [b for b in boxes if b[2] == b"moov"]
    if moov and rng.random() < 0.5:  # swap two children of moov (trak, mvhd, udta...)
        offset, size, _ = moov[0]
        children = _mp4_boxes(data, offset + 8, offset + size)
        if len(children) >= 2:
            a, b = sorted(rng.sample(range(len(children)), 2))
            (pa, sa, _), (pb, sb, _) = children[a], children[b]
            return data[:pa] + data[pb:pb + sb] + data[pa + sa:pb] + data[pa:pa + sa] + data[pb + sb:]
    if len(boxes) >= 2:
        a, b = sorted(rng.sample(range(len(boxes)), 2))
        (pa, sa, _), (pb, sb, _) = boxes[a], boxes[b]
        return data[:pa] + data[pb:pb + sb] + data[pa + sa:pb] + data[pa:pa + sa] + data[pb + sb:]
    return _flip(rng, data)


_MKV_IDS = (b"\x18\x53\x80\x67", b"\x1f\x43\xb6\x75", b"\x16\x54\xae\x6b", b"\xa3", b"\x1c\x53\xbb\x6b")


def _huge_size(rng: random.Random, data: bytes) -> bytes:
    out = bytearray(data)
    boxes = _mp4_boxes(data)
    if boxes and boxes[0][2] == b"ftyp":  # MP4: a box, or one inside moov, claims to be enormous
        moov = [b for b in boxes if b[2] == b"moov"]
        candidates = boxes + (_mp4_boxes(data, moov[0][0] + 8, moov[0][0] + moov[0][1]) if moov else [])
        offset = rng.choice(candidates)[0]
        out[offset:offset + 4] = struct.pack(">I", rng.choice([0xFFFFFFFF, 0x7FFFFFFF, len(data) * 1000]))
        return bytes(out)
    # Matroska: an element's size (an 8-byte EBML number) set to nearly 2**56
    positions = [i for ident in _MKV_IDS for i in range(len(data)) if data.startswith(ident, i)][:200]
    if not positions:
        return _flip(rng, data)
    pos = rng.choice(positions)
    ident = next(i for i in _MKV_IDS if data.startswith(i, pos))
    size_at = pos + len(ident)
    out[size_at:size_at + 8] = b"\x01\xff\xff\xff\xff\xff\xff\xf0"[: max(0, min(8, len(out) - size_at))]
    return bytes(out)


def _flip_audio(rng: random.Random, data: bytes, path: str) -> bytes:
    """Damage inside or just before one audio packet (a block header in Matroska)."""
    with open(path, "wb") as handle:
        handle.write(data)
    with av.open(path) as container:
        packets = [(p.pos, p.size) for p in container.demux(audio=0) if p.size > 0 and p.pos is not None]
    if not packets:
        return _flip(rng, data)
    pos, size = rng.choice(packets)
    out = bytearray(data)
    start = max(0, pos - 4)
    out[start + rng.randrange(size + 4)] ^= 0xFF
    return bytes(out)


def _packets(data: bytes, path: str, kind: str):
    with open(path, "wb") as handle:
        handle.write(data)
    try:
        with av.open(path) as container:
            streams = container.streams.video if kind == "video" else container.streams.audio
            return [(p.pos, p.size) for p in container.demux(streams[0]) if p.size > 0 and p.pos is not None]
    finally:
        os.remove(path)


def _garble_packet(rng: random.Random, data: bytes, path: str) -> bytes:
    """Random bytes over one video packet in the middle (not the first): one damaged frame."""
    packets = _packets(data, path, "video")
    pos, size = packets[rng.randrange(2, len(packets) - 1)]
    out = bytearray(data)
    out[pos:pos + size] = bytes(rng.randrange(256) for _ in range(size))
    return bytes(out)


def _mkv_block_id(rng: random.Random, data: bytes, path: str) -> bytes:
    """The SimpleBlock ID (0xA3) before one audio block flipped: the demuxer loses the rest of the cluster."""
    packets = [p for p in _packets(data, path, "audio") if data[p[0] - 3] == 0xA3]
    pos, _ = packets[rng.randrange(len(packets) // 2)]
    out = bytearray(data)
    out[pos - 3] ^= 0xFF
    return bytes(out)


def make_case(seed: int, kind: str, bases: Dict[str, bytes], folder: str) -> Case:
    """Write the input of case ``seed`` of ``kind`` under ``folder``; its output goes to a folder of its own."""
    rng = random.Random(seed)
    media = ["mp4", "faststart.mp4", "mkv", "mov"]
    name = rng.choice(media)
    data = bases[name]
    ext = name.rsplit(".", 1)[-1]
    source_frames: Optional[int] = BASE_FRAMES
    scratch = os.path.join(folder, f"scratch_{seed}.{ext}")
    if kind == "garble_packet":
        data = _garble_packet(rng, data, scratch)
    elif kind == "mkv_block_id":
        data, ext = _mkv_block_id(rng, bases["mkv"], os.path.join(folder, f"scratch_{seed}.mkv")), "mkv"
    elif kind == "latin1_title":
        data, ext = bases["titled.mp4"].replace(b"Zzzzzzz", "Caf\xe9 zz".encode("latin-1")), "mp4"
    elif kind == "ftyp_brand":
        name = rng.choice(["mp4", "faststart.mp4", "mov"])
        out = bytearray(bases[name])
        out[16 + rng.randrange(4)] ^= 0x80  # a compatible brand's byte, made non-ASCII
        data, ext = bytes(out), name.rsplit(".", 1)[-1]
    elif kind == "flip":
        data = _flip(rng, data)
    elif kind == "flip_header":
        data = _flip(rng, data, region=512)
    elif kind == "truncate":
        data = data[: rng.randrange(1, len(data))]
    elif kind == "swap_boxes":
        name = rng.choice(["mp4", "faststart.mp4", "mov"])
        ext = name.rsplit(".", 1)[-1]
        data = _swap_boxes(rng, bases[name])
    elif kind == "huge_size":
        data = _huge_size(rng, data)
    elif kind == "wrong_extension":
        ext = rng.choice([e for e in ("mp4", "mkv", "mov", "avi", "webm", "txt") if e != ext])
    elif kind == "flip_audio":
        name = rng.choice(["mp4", "mkv"])
        ext = name
        data = _flip_audio(rng, bases[name], os.path.join(folder, f"probe_{seed}.{name}"))
        os.remove(os.path.join(folder, f"probe_{seed}.{name}"))
    elif kind.startswith("frames_"):
        key = next(k for k in bases if k.startswith(kind))
        data, ext = bases[key], key.rsplit(".", 1)[-1]
        source_frames = int(kind.split("_")[1])
    elif kind == "audio_only":
        data, ext, source_frames = bases["audio.m4a"], "m4a", None
    elif kind.startswith("image_"):
        ext = kind.split("_")[1]
        data, source_frames = bases[f"image.{ext}"], None
    else:
        raise ValueError(kind)
    case_dir = os.path.join(folder, f"case_{seed}_{kind}")
    os.makedirs(os.path.join(case_dir, "out"))
    path = os.path.join(case_dir, f"in.{ext}")
    with open(path, "wb") as handle:
        handle.write(data)
    return Case(seed, kind, path, os.path.join(case_dir, "out", "out.mp4"), source_frames)


# --- running and checking -----------------------------------------------------------------------------------


def _argv(case: Case) -> List[str]:
    return ["stabilize", case.input, "-o", case.output, "--method", "translation-filter", "--quiet"]


def _env() -> dict:
    # one thread each: the clips are tiny, and more threads only compete for the cores
    return dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p), OMP_NUM_THREADS="1")


def run_in_one_process(cases: List[Case]) -> List[dict]:
    payload = json.dumps([{"input": c.input, "argv": _argv(c), "timeout": CASE_TIMEOUT_S} for c in cases])
    result = subprocess.run([sys.executable, "-c", _DRIVER], input=payload, capture_output=True, text=True,
                            env=_env(), timeout=CASE_TIMEOUT_S * len(cases))
    assert result.returncode == 0, f"the driver failed (a hang ends it with 3):\n{result.stderr[-3000:]}"
    return json.loads(result.stdout.strip().splitlines()[-1])


def run_in_own_processes(cases: List[Case]) -> List[dict]:
    results = []
    for case in cases:
        reference = subprocess.run([sys.executable, "-c", _DRIVER.split("def run_case")[0]
                                    + f"print(decodable_frames({case.input!r}))"],
                                   capture_output=True, text=True, env=_env(), timeout=CASE_TIMEOUT_S)
        assert reference.returncode == 0, reference.stderr[-2000:]
        try:
            run = subprocess.run([sys.executable, "-m", "stn_stab", *_argv(case)], capture_output=True, text=True,
                                 env=_env(), timeout=CASE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"seed {case.seed} ({case.kind}): hung for {CASE_TIMEOUT_S} s")
        results.append({"code": run.returncode, "stderr": run.stderr,
                        "reference_frames": int(reference.stdout.strip())})
    return results


def _output_frames(path: str) -> int:
    with av.open(path) as container:
        return sum(1 for _ in container.decode(video=0))


def check(case: Case, result: dict, digest: str) -> List[str]:
    """The invariants the case broke (none: it passed)."""
    broken = []
    code, err = result["code"], result["stderr"]
    if code not in (0, 2):
        broken.append(f"exit code {code}")
    if "Traceback" in err or "Exception ignored" in err:
        broken.append("a traceback on stderr")
    if hashlib.sha256(open(case.input, "rb").read()).hexdigest() != digest:
        broken.append("the input changed")
    left = sorted(os.listdir(os.path.dirname(case.output)))
    expected = ["out.mp4"] if code == 0 else []
    if left != expected:
        broken.append(f"left in the output folder: {left}")
    reference = result["reference_frames"]
    if code == 0 and os.path.exists(case.output):
        skipped = sum(int(n) for n in __import__("re").findall(r"(\d+) damaged video packet", err))
        got = _output_frames(case.output)
        if got + skipped < reference:
            broken.append(f"{got} frames written (+{skipped} reported skipped) of {reference} decodable")
        warned = "stn-stab: warning:" in err and ("ended after" in err or "damaged video packet" in err)
        if case.source_frames is not None and got < case.source_frames and not warned:
            broken.append(f"silent truncation: {got} of the clip's {case.source_frames} frames, no warning")
    if code == 2 and reference >= 2:
        broken.append(f"refused, but FFmpeg decodes {reference} frames: {err.strip()[-300:]}")
    return broken


def _run_and_check(cases: List[Case], runner: Callable[[List[Case]], List[dict]]) -> None:
    digests = [hashlib.sha256(open(c.input, "rb").read()).hexdigest() for c in cases]
    results = runner(cases)
    failures = []
    for case, result, digest in zip(cases, results, digests, strict=True):
        broken = check(case, result, digest)
        if broken:
            failures.append(f"seed {case.seed} ({case.kind}, {os.path.basename(case.input)}): {'; '.join(broken)}"
                            f"\n    stderr: {result['stderr'].strip()[-400:]}")
    codes = sorted({r["code"] for r in results})
    assert not failures, f"{len(failures)} of {len(cases)} cases broke an invariant:\n" + "\n".join(failures)
    assert 0 in codes and 2 in codes  # the mix holds files that work and files that are refused


class TestFuzzCommandLine:
    def test_default_cases(self, bases, tmp_path):
        cases = [make_case(1000 + i, kind, bases, str(tmp_path)) for i, kind in enumerate(FAST_KINDS)]
        _run_and_check(cases, run_in_one_process)

    @pytest.mark.slow
    def test_many_cases_each_in_its_own_process(self, bases, tmp_path):
        kinds = sorted(set(FAST_KINDS))
        cases = [make_case(seed, kinds[seed % len(kinds)], bases, str(tmp_path)) for seed in range(SLOW_CASES)]
        _run_and_check(cases, run_in_own_processes)

    @pytest.mark.slow
    def test_many_byte_level_cases(self, bases, tmp_path):
        kinds = ["flip", "flip_header", "truncate", "swap_boxes", "huge_size", "flip_audio", "garble_packet",
                 "mkv_block_id", "ftyp_brand"]
        cases = [make_case(50_000 + seed, kinds[seed % len(kinds)], bases, str(tmp_path))
                 for seed in range(SLOW_CASES)]
        _run_and_check(cases, run_in_one_process)


class TestMutations:
    """The mutations do what they say (else the fuzzing would test less than it claims)."""

    def test_seeded(self, bases, tmp_path):
        one = make_case(7, "flip", bases, str(tmp_path / "a"))
        two = make_case(7, "flip", bases, str(tmp_path / "b"))
        assert open(one.input, "rb").read() == open(two.input, "rb").read()

    @pytest.mark.parametrize("kind", ["flip", "flip_header", "truncate", "swap_boxes", "huge_size", "flip_audio",
                                      "garble_packet", "mkv_block_id", "latin1_title", "ftyp_brand"])
    def test_changes_the_bytes(self, bases, tmp_path, kind):
        for seed in range(5):
            case = make_case(seed, kind, bases, str(tmp_path))
            data = open(case.input, "rb").read()
            assert data not in bases.values() and len(data) > 0

    def test_swapped_boxes_are_boxes(self, bases):
        rng = random.Random(3)
        swapped = _swap_boxes(rng, bases["mp4"])
        assert len(swapped) == len(bases["mp4"])
        assert sorted(b[2] for b in _mp4_boxes(swapped)) == sorted(b[2] for b in _mp4_boxes(bases["mp4"]))

    def test_degenerate_inputs(self, bases, tmp_path):
        assert np.frombuffer(bases["image.png"][:8], np.uint8).tobytes() == b"\x89PNG\r\n\x1a\n"
        for kind, ext in (("frames_0", "mkv"), ("frames_1", "mp4"), ("audio_only", "m4a"), ("image_jpg", "jpg")):
            assert make_case(0, kind, bases, str(tmp_path)).input.endswith(f".{ext}")
