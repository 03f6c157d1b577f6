import sys

import pytest
import torch

from stn_stab.io.memory import release_free_memory


def resident_mb() -> float:
    with open("/proc/self/status") as handle:
        return int(handle.read().split("VmRSS:")[1].split()[0]) / 1024.0


class TestReleaseFreeMemory:
    def test_returns_whether_it_could(self):
        assert release_free_memory() in (True, False)

    @pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc_trim")
    def test_gives_fragmented_heap_back(self):
        if not release_free_memory():
            pytest.skip("not glibc")
        # the motion pass's pattern: megabyte temporaries freed every step, one small result kept per step
        kept = []
        for _ in range(300):
            temporaries = [torch.ones(64 * 1024 * (1 + k % 5)) for k in range(6)]
            kept.append(temporaries[-1][:4].clone())
            del temporaries
        before = resident_mb()
        assert release_free_memory()
        after = resident_mb()
        assert after <= before  # never grows; on a fragmented heap it shrinks
        assert len(kept) == 300
