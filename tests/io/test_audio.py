import io
import subprocess
import warnings

import av
import pytest
import torch

from stn_stab.io.audio import AudioPassthrough, StreamDroppedWarning, muxer_takes_stream
from stn_stab.io.errors import NotAVideoError
from stn_stab.io.video import VideoWriter


def source_audio_times(path):
    with av.open(path) as container:
        return [float(p.dts * p.time_base) for p in container.demux(audio=0) if p.size > 0]


def audio_codecs(path):
    with av.open(path) as container:
        return [(stream.codec_context.name, sum(p.size > 0 for p in container.demux(stream)))
                for stream in container.streams.audio]


def open_output(path):
    """An output container with one video stream, as the writer sets it up (audio must be added next)."""
    output = av.open(path, "w")
    stream = output.add_stream("libx264", rate=25)
    stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
    return output, stream


class TestAudioPassthrough:
    def test_mux_until_respects_the_time_limit(self, tmp_path, audio_mp4):
        times = source_audio_times(audio_mp4.path)
        output, _ = open_output(str(tmp_path / "out.mp4"))
        audio = AudioPassthrough(audio_mp4.path, output)
        assert audio.active and not audio.reencoded
        audio.mux_until(0.5)
        assert audio.packets_written == sum(t <= 0.5 for t in times)
        audio.mux_until(0.5)  # nothing new before the same limit
        assert audio.packets_written == sum(t <= 0.5 for t in times)
        audio.finish()
        assert audio.packets_written == len(times)
        output.close()

    def test_stream_copied_from_template(self, tmp_path, audio_mp4):
        output, _ = open_output(str(tmp_path / "out.mkv"))
        audio = AudioPassthrough(audio_mp4.path, output)
        out_stream = output.streams.audio[0]
        assert out_stream.codec_context.name == "aac"
        assert out_stream.codec_context.sample_rate == 44100
        audio.close()
        output.close()

    def test_inactive_without_audio(self, tmp_path, square_mp4):
        output, _ = open_output(str(tmp_path / "out.mp4"))
        audio = AudioPassthrough(square_mp4.path, output)
        assert not audio.active
        audio.mux_until(1.0)
        audio.finish()
        assert audio.packets_written == 0 and len(output.streams.audio) == 0
        output.close()

    def test_reencodes_codec_the_container_cannot_hold(self, tmp_path, pcm_u8_mkv):
        output, _ = open_output(str(tmp_path / "out.mp4"))
        assert "pcm_u8" not in output.supported_codecs
        audio = AudioPassthrough(pcm_u8_mkv.path, output)
        assert audio.reencoded
        assert output.streams.audio[0].codec_context.name == "aac"
        audio.close()
        output.close()

    def test_bad_source(self, tmp_path, garbage_mp4):
        output, _ = open_output(str(tmp_path / "out.mp4"))
        with pytest.raises(NotAVideoError):
            AudioPassthrough(garbage_mp4, output)
        output.close()

    def test_reencodes_a_codec_the_muxer_lists_but_refuses(self, tmp_path, flac_mkv):
        path = str(tmp_path / "out.mov")
        output, _ = open_output(path)
        audio = AudioPassthrough(flac_mkv.path, output)
        assert audio.reencoded
        audio.finish()  # the first packet writes the header: a copied FLAC stream would fail here
        output.close()
        assert audio_codecs(path) == [("aac", audio.packets_written)]

    def test_copies_that_codec_where_the_muxer_takes_it(self, tmp_path, flac_mkv):
        path = str(tmp_path / "out.mp4")
        output, _ = open_output(path)
        audio = AudioPassthrough(flac_mkv.path, output)
        assert not audio.reencoded
        audio.finish()
        output.close()
        assert audio_codecs(path) == [("flac", audio.packets_written)]


class TestMuxerTakesStream:
    @pytest.mark.parametrize(("muxer", "expected"), [("mp4", True), ("matroska", True), ("mov", False)])
    def test_flac(self, flac_mkv, muxer, expected):
        with av.open(flac_mkv.path) as source:
            assert muxer_takes_stream(muxer, source.streams.audio[0]) is expected

    def test_listed_is_not_enough(self, flac_mkv):
        # the case the header write is there for: mov's codec list has FLAC
        with av.open(io.BytesIO(), "w", format="mov") as mov:
            assert "flac" in mov.supported_codecs
        with av.open(flac_mkv.path) as source:
            assert not muxer_takes_stream("mov", source.streams.audio[0])

    def test_unlisted_codec(self, pcm_u8_mkv):
        with av.open(pcm_u8_mkv.path) as source:
            assert not muxer_takes_stream("mp4", source.streams.audio[0])

    def test_aac_everywhere_the_cli_writes(self, audio_mp4):
        with av.open(audio_mp4.path) as source:
            stream = source.streams.audio[0]
            assert all(muxer_takes_stream(muxer, stream) for muxer in ("mp4", "ipod", "mov", "matroska"))


def _ffmpeg() -> str:
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError as err:
        pytest.skip(f"no ffmpeg executable: {err}")


@pytest.fixture(scope="module")
def multi_track_mkv(tmp_path_factory):
    """1.2 s of video, two audio tracks (AAC English, Opus French 'Commentary') and an English SubRip track,
    made by the ffmpeg command line (PyAV cannot encode subtitles)."""
    folder = tmp_path_factory.mktemp("multi")
    srt = folder / "s.srt"
    srt.write_text("1\n00:00:00,000 --> 00:00:00,500\nHello\n\n2\n00:00:00,500 --> 00:00:01,000\nWorld\n")
    path = str(folder / "multi.mkv")
    command = [_ffmpeg(), "-v", "error", "-y", "-f", "lavfi", "-i", "testsrc=size=64x48:rate=25:duration=1.2",
               "-f", "lavfi", "-i", "sine=f=440:d=1.2", "-f", "lavfi", "-i", "sine=f=880:d=1.2", "-i", str(srt),
               "-map", "0", "-map", "1", "-map", "2", "-map", "3", "-c:v", "libx264", "-c:a:0", "aac",
               "-c:a:1", "libopus", "-c:s", "srt", "-metadata:s:a:0", "language=eng", "-metadata:s:a:1",
               "language=fra", "-metadata:s:a:1", "title=Commentary", "-metadata:s:s:0", "language=eng", path]
    result = subprocess.run(command, capture_output=True, text=True, timeout=60)
    if result.returncode != 0:
        pytest.skip(f"this ffmpeg cannot make the multi-track file: {result.stderr[-200:]}")
    return path


def _streams(path):
    with av.open(path) as container:
        counts = {s.index: 0 for s in container.streams}
        for packet in container.demux():
            if packet.size > 0:
                counts[packet.stream.index] += 1
        return [(s.type, s.codec_context.name, s.metadata.get("language"), s.metadata.get("title"), counts[s.index])
                for s in container.streams]


class TestEveryStream:
    """Every audio and subtitle stream is kept where the output container can hold it, else named in a warning."""

    def _write(self, source, path):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with VideoWriter(path, 25, 64, 48, audio_from=source) as writer:
                writer.write(torch.zeros(30, 3, 48, 64))
        return writer, [str(w.message) for w in caught if issubclass(w.category, StreamDroppedWarning)]

    def test_all_kept_in_matroska(self, multi_track_mkv, tmp_path):
        path = str(tmp_path / "out.mkv")
        writer, dropped = self._write(multi_track_mkv, path)
        source, out = _streams(multi_track_mkv), _streams(path)
        assert dropped == [] and writer.dropped_streams == [] and writer.has_audio
        assert [s[:4] for s in out[1:]] == [s[:4] for s in source[1:]] == [
            ("audio", "aac", "eng", None), ("audio", "opus", "fra", "Commentary"), ("subtitle", "srt", "eng", None)]
        assert [s[4] for s in out[1:]] == [s[4] for s in source[1:]]  # every packet of each
        assert writer.kept_streams == ["stream #1 (audio, aac, eng)", "stream #2 (audio, opus, fra, 'Commentary')",
                                       "stream #3 (subtitle, srt, eng)"]

    def test_mp4_keeps_the_audio_and_names_the_subtitles_it_drops(self, multi_track_mkv, tmp_path):
        path = str(tmp_path / "out.mp4")
        writer, dropped = self._write(multi_track_mkv, path)
        assert dropped == [f"{multi_track_mkv}: stream #3 (subtitle, srt, eng) cannot be kept in a mp4 output; "
                           "dropped; a .mkv output keeps it"]
        assert [s[:3] for s in _streams(path)[1:]] == [("audio", "aac", "eng"), ("audio", "opus", "fra")]

    def test_mov_reencodes_what_it_cannot_copy(self, multi_track_mkv, tmp_path):
        path = str(tmp_path / "out.mov")
        writer, dropped = self._write(multi_track_mkv, path)
        assert len(dropped) == 1 and writer.audio_reencoded  # Opus: MOV lists it but refuses it
        assert [s[:3] for s in _streams(path)[1:]] == [("audio", "aac", "eng"), ("audio", "aac", "fra")]
