import pytest

from stn_stab import io as stn_io
from stn_stab.io.errors import (
    CorruptVideoError,
    NotAVideoError,
    NoVideoStreamError,
    OutputPathError,
    OutputWriteError,
    TooFewFramesError,
    VideoError,
    VideoNotFoundError,
)


class TestErrorTypes:
    @pytest.mark.parametrize(
        "error, builtins",
        [
            (VideoNotFoundError, (FileNotFoundError, OSError)),
            (NotAVideoError, (ValueError,)),
            (NoVideoStreamError, (ValueError,)),
            (TooFewFramesError, (ValueError,)),
            (CorruptVideoError, (ValueError,)),
            (OutputPathError, (ValueError, OSError)),
            (OutputWriteError, (OSError,)),
        ],
    )
    def test_hierarchy(self, error, builtins):
        instance = error("clip.mp4: message")
        assert isinstance(instance, VideoError) and isinstance(instance, Exception)
        for builtin in builtins:
            assert isinstance(instance, builtin)
        assert str(instance) == "clip.mp4: message"

    def test_reexported(self):
        for name in [
            "VideoError",
            "VideoNotFoundError",
            "NotAVideoError",
            "NoVideoStreamError",
            "TooFewFramesError",
            "CorruptVideoError",
            "OutputPathError",
            "OutputWriteError",
        ]:
            assert getattr(stn_io, name) is getattr(__import__("stn_stab.io.errors", fromlist=[name]), name)
        for name in stn_io.__all__:
            assert hasattr(stn_io, name)
