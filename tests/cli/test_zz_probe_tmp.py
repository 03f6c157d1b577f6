import contextlib
import io
import time
import traceback

import pytest

from stn_stab.__main__ import main

NAMES = ["plain_mp4","full_mp4","odd_mkv","gray_mkv","tenbit_clip","alpha_mov","small_mp4","one_frame_mp4","zero_frame_mp4","audio_only_m4a","garbage_mp4","truncated_mp4"]
@pytest.mark.parametrize("name", NAMES)
def test_probe(name, request, tmp_path):
    c = request.getfixturevalue(name)
    path = c if isinstance(c, str) else c.path
    err = io.StringIO(); out = io.StringIO(); t = time.time()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(["stabilize", path, "-o", str(tmp_path / "o.mp4"), "--quiet", "--batch-size", "4"])
        except BaseException:
            traceback.print_exc(); code = "EXC"
    print(f"\nPROBE {name}: code={code} {time.time()-t:.2f}s stderr={err.getvalue()!r}")
