"""Time every smoothing filter on a 10,000-frame, 8-parameter trajectory (B = 1), eager and scripted.

Run: ``OMP_NUM_THREADS=1 PYTHONPATH=. python bench/bench_smoothing.py [--frames 10000] [--params 8]``.
Prints the median of 5 timed runs after 2 warm-up runs, in milliseconds.
"""

import argparse
import statistics
import time
import warnings
from typing import Callable, Dict, List

import torch
from torch import Tensor, nn

from stn_stab.smoothing import (
    EWMA,
    Butterworth,
    DualEWMA,
    DualMovingAverage,
    FFTLowPass,
    Gaussian,
    Kalman,
    MovingAverage,
)


def filters() -> Dict[str, nn.Module]:
    return {
        "moving_average(20, causal)": MovingAverage(20, causal=True),
        "moving_average(20, centred)": MovingAverage(20, causal=False),
        "dual_moving_average(20)": DualMovingAverage(20),
        "ewma(alpha=0.1)": EWMA(0.1),
        "dual_ewma(20)": DualEWMA(20),
        "butterworth(2, 20, zero-phase)": Butterworth(2, 20.0),
        "butterworth(2, 60, zero-phase)": Butterworth(2, 60.0),
        "butterworth(2, 60, causal)": Butterworth(2, 60.0, zero_phase=False),
        "gaussian(12)": Gaussian(12.0),
        "kalman(50)": Kalman(50.0),
        "kalman(50, rts)": Kalman(50.0, smoother=True),
        "fft(100)": FFTLowPass(100.0),
    }


def median_ms(run: Callable[[], Tensor], warmup: int = 2, repeats: int = 5) -> float:
    for _ in range(warmup):
        run()
    times: List[float] = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--params", type=int, default=8)
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    args = parser.parse_args()
    warnings.filterwarnings("ignore", category=FutureWarning)  # torch.jit.script deprecation notice

    generator = torch.Generator().manual_seed(0)
    dtype = getattr(torch, args.dtype)
    shape = (1, args.frames, args.params)
    path = torch.randn(shape, generator=generator, dtype=dtype).cumsum(1)
    path = path + 0.5 * torch.randn(shape, generator=generator, dtype=dtype)

    print(f"path {tuple(path.shape)} {args.dtype}, threads={torch.get_num_threads()}; median of 5, ms")
    print(f"{'filter':34s} {'eager':>9s} {'scripted':>9s} {'eager+grad':>11s}")
    for name, module in filters().items():
        scripted = torch.jit.script(module)
        leaf = path.clone().requires_grad_(True)

        def forward_backward(module: nn.Module = module, leaf: Tensor = leaf) -> Tensor:
            out = module(leaf)
            out.sum().backward()
            return out

        with torch.no_grad():
            eager = median_ms(lambda module=module: module(path))
            script = median_ms(lambda scripted=scripted: scripted(path))
        grad = median_ms(forward_backward)
        print(f"{name:34s} {eager:9.2f} {script:9.2f} {grad:11.2f}")


if __name__ == "__main__":
    main()
