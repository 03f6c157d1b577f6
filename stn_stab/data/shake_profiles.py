r"""Named camera-shake profiles for ``make-dataset --shake``: the kinds of shake a stabiliser meets.

Every profile makes a ``(T, 4)`` shake ``(log_scale, angle_rad, dx_frac, dy_frac)`` per frame, as
:mod:`stn_stab.data.jitter` (a similarity about the frame centre; shifts are fractions of the frame width / height),
from a generator, at a frame rate (the profiles are defined in hertz and seconds). ``pan`` also makes an
*intended* path: the camera motion the operator meant, which the ground truth keeps (see :class:`ProfileShake`).

Parameters (:data:`PROFILE_PARAMETERS`; amplitudes are of the shake itself, before the dataset's crop):

* ``thesis``: Algorithm 1 as the thesis ran it: uniform in ``+-1 deg``, ``+-3 %`` shift, ``+-0.02`` log scale per
  frame, EWMA weight 0.5 (:func:`~stn_stab.data.jitter.random_shake_path`'s defaults; ``make-dataset``'s
  ``--max-*`` / ``--ewma-alpha`` / ``--pool`` apply to this profile only).
* ``drift``: slow wander: Gaussian noise through two cascaded EWMAs of time constant 1.5 s each (a critically
  damped low-pass, -3 dB at about 0.07 Hz), scaled to a standard deviation of 2.5 % shift, 0.4 deg and 0.004 log
  scale, started in its stationary state. Nearly all its power (> 95 %) lies below 0.5 Hz.
* ``walking``: a step frequency ``f`` drawn per clip in 1.5-2.5 Hz; a vertical bob ``1.2 % sin(2 pi f t)`` of the
  height, a sideways sway ``0.8 % sin(pi f t)`` of the width and a roll ``0.5 deg sin(pi f t)`` (once per stride,
  two steps), random phases, plus hand jitter (uniform ``+-0.15 deg``, ``+-0.3 %``, ``+-0.002`` log scale, EWMA
  0.5). The vertical shake's dominant frequency is ``f``.
* ``vehicle``: engine / road vibration: per parameter three sinusoids at frequencies drawn in
  5-15 Hz (at most 0.45 x the frame rate, below Nyquist), random phases, total standard deviation 0.25 % shift
  and 0.08 deg; plus bumps at random times (a Poisson process, 0.3 per second): a damped 3 Hz oscillation
  (decay time 0.2 s) of 1.5 % vertical shift and 0.3 deg, random sign. The sideways shake's dominant frequency
  lies in 5-15 Hz.
* ``pan``: an intentional, eased (smoothstep) motion over the clip, drawn per clip: a pan along x or y of 8 % of
  the frame (from -4 % to +4 %) or a zoom in or out between scale 1 and 1.08; plus hand-held jitter
  (:func:`~stn_stab.data.jitter.random_shake_path` at half the thesis's bounds, EWMA 0.5). The intended part is
  in the ground truth too: a stabiliser should keep it and remove the jitter.
"""

import math
from typing import Dict, List, NamedTuple, Optional

import torch
from torch import Tensor

from stn_stab.data.jitter import random_shake_path

__all__ = ["PROFILE_PARAMETERS", "SHAKE_PROFILES", "ProfileShake", "profile_shake"]

#: the profiles, ``thesis`` (the default) first
SHAKE_PROFILES: List[str] = ["thesis", "drift", "walking", "vehicle", "pan"]

#: every profile's parameters, as the module docstring describes them (recorded in the dataset manifest)
PROFILE_PARAMETERS: Dict[str, Dict[str, object]] = {
    "thesis": {"max_angle_deg": 1.0, "max_shift_frac": 0.03, "max_log_scale": 0.02, "ewma_alpha": 0.5},
    "drift": {"time_constant_s": 1.5, "std_shift_frac": 0.025, "std_angle_deg": 0.4, "std_log_scale": 0.004},
    "walking": {"step_hz": [1.5, 2.5], "bob_frac": 0.012, "sway_frac": 0.008, "roll_deg": 0.5,
                "jitter_max_angle_deg": 0.15, "jitter_max_shift_frac": 0.003, "jitter_max_log_scale": 0.002,
                "jitter_ewma_alpha": 0.5},
    "vehicle": {"vibration_hz": [5.0, 15.0], "vibration_max_fraction_of_fps": 0.45, "sinusoids": 3,
                "vibration_std_shift_frac": 0.0025, "vibration_std_angle_deg": 0.08, "bumps_per_s": 0.3,
                "bump_hz": 3.0, "bump_decay_s": 0.2, "bump_shift_frac": 0.015, "bump_angle_deg": 0.3},
    "pan": {"kinds": ["pan-x", "pan-y", "zoom-in", "zoom-out"], "pan_frac": 0.08, "zoom_scale": 1.08,
            "easing": "smoothstep", "jitter_max_angle_deg": 0.5, "jitter_max_shift_frac": 0.015,
            "jitter_max_log_scale": 0.01, "jitter_ewma_alpha": 0.5},
}


class ProfileShake(NamedTuple):
    """A profile's draw for one clip.

    Attributes:
        shake: ``(T, 4)`` the shake of the unstable frames relative to the ground truth ("GT -> unstable").
        intended: ``(T, 4)`` the intended camera motion the ground truth itself gets (relative to the source
            frames), or ``None`` (the ground truth is the source).
        details: what was drawn for the clip (a step frequency, the pan's kind...), for the manifest.
    """

    shake: Tensor
    intended: Optional[Tensor]
    details: Dict[str, object]


def _uniform(generator: torch.Generator, low: float, high: float) -> float:
    return low + (high - low) * float(torch.rand((), generator=generator, dtype=torch.float64))


def _stationary_ewma_noise(num: int, alpha: float, generator: torch.Generator, columns: int) -> Tensor:
    """``(num, columns)`` Gaussian noise through two cascaded EWMAs of weight ``alpha`` (a critically damped
    second-order low-pass: -40 dB per decade), unit standard deviation, started in its stationary state (a burn-in
    of ten time constants is filtered and dropped)."""
    burn = int(math.ceil(10.0 / alpha))
    noise = torch.randn(burn + num, columns, generator=generator, dtype=torch.float64)
    impulse = torch.zeros(burn + num, 1, dtype=torch.float64)
    impulse[0] = 1.0

    def cascade(values: Tensor) -> Tensor:
        for _ in range(2):
            out = torch.empty_like(values)
            state = torch.zeros_like(values[0])
            for t in range(values.shape[0]):
                state = alpha * values[t] + (1.0 - alpha) * state
                out[t] = state
            values = out
        return values

    gain = float(cascade(impulse).square().sum().sqrt())  # the output's standard deviation for unit white noise
    return cascade(noise)[burn:] / gain


def _jitter(num: int, generator: torch.Generator, params: Dict[str, object]) -> Tensor:
    return random_shake_path(num, generator, float(params["jitter_max_angle_deg"]),
                             float(params["jitter_max_shift_frac"]), float(params["jitter_max_log_scale"]),
                             float(params["jitter_ewma_alpha"]), dtype=torch.float64)


def _sinusoids(times: Tensor, generator: torch.Generator, low_hz: float, high_hz: float, count: int,
               std: float) -> Tensor:
    """A sum of ``count`` sinusoids at frequencies uniform in ``[low_hz, high_hz]``, random phases, whose standard
    deviation is ``std`` (equal amplitudes)."""
    total = torch.zeros_like(times)
    amplitude = std * math.sqrt(2.0 / count)
    for _ in range(count):
        frequency = _uniform(generator, low_hz, high_hz)
        phase = _uniform(generator, 0.0, 2.0 * math.pi)
        total = total + amplitude * torch.sin(2.0 * math.pi * frequency * times + phase)
    return total


def profile_shake(profile: str, num_frames: int, generator: torch.Generator, fps: float = 30.0) -> ProfileShake:
    """Draw a clip's shake of ``profile`` (module docstring), ``num_frames`` frames at ``fps``, from ``generator``.

    Args:
        profile: one of :data:`SHAKE_PROFILES`.
        num_frames: ``T >= 1``.
        generator: a CPU generator; the same state gives the same shake.
        fps: the clip's frame rate (frequencies and time constants are in hertz and seconds).

    Returns:
        :class:`ProfileShake`, float64.

    Raises:
        ValueError: an unknown profile, ``num_frames < 1`` or a non-positive ``fps``.
    """
    if profile not in SHAKE_PROFILES:
        raise ValueError(f"unknown shake profile {profile!r}; choose one of {', '.join(SHAKE_PROFILES)}")
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    if not (math.isfinite(fps) and fps > 0.0):
        raise ValueError(f"fps must be positive, got {fps}")
    params = PROFILE_PARAMETERS[profile]
    times = torch.arange(num_frames, dtype=torch.float64) / fps
    deg = math.pi / 180.0
    if profile == "thesis":
        shake = random_shake_path(num_frames, generator, float(params["max_angle_deg"]),
                                  float(params["max_shift_frac"]), float(params["max_log_scale"]),
                                  float(params["ewma_alpha"]), dtype=torch.float64)
        return ProfileShake(shake, None, {})
    if profile == "drift":
        alpha = 1.0 - math.exp(-1.0 / (float(params["time_constant_s"]) * fps))
        std = torch.tensor([float(params["std_log_scale"]), float(params["std_angle_deg"]) * deg,
                            float(params["std_shift_frac"]), float(params["std_shift_frac"])], dtype=torch.float64)
        return ProfileShake(_stationary_ewma_noise(num_frames, alpha, generator, 4) * std, None,
                            {"ewma_alpha": alpha})
    if profile == "walking":
        low, high = params["step_hz"]
        step = _uniform(generator, float(low), float(high))
        bob_phase, sway_phase = _uniform(generator, 0.0, 2 * math.pi), _uniform(generator, 0.0, 2 * math.pi)
        sway = torch.sin(math.pi * step * times + sway_phase)
        shake = torch.zeros(num_frames, 4, dtype=torch.float64)
        shake[:, 1] = float(params["roll_deg"]) * deg * sway
        shake[:, 2] = float(params["sway_frac"]) * sway
        shake[:, 3] = float(params["bob_frac"]) * torch.sin(2.0 * math.pi * step * times + bob_phase)
        return ProfileShake(shake + _jitter(num_frames, generator, params), None, {"step_hz": step})
    if profile == "vehicle":
        low, high = params["vibration_hz"]
        high = min(float(high), float(params["vibration_max_fraction_of_fps"]) * fps)
        low = min(float(low), high)
        count = int(params["sinusoids"])
        shift_std, angle_std = float(params["vibration_std_shift_frac"]), float(params["vibration_std_angle_deg"]) * deg
        shake = torch.zeros(num_frames, 4, dtype=torch.float64)
        shake[:, 1] = _sinusoids(times, generator, low, high, count, angle_std)
        shake[:, 2] = _sinusoids(times, generator, low, high, count, shift_std)
        shake[:, 3] = _sinusoids(times, generator, low, high, count, shift_std)
        # bumps: a Poisson process of damped oscillations, mostly vertical
        duration = num_frames / fps
        num_bumps = int(torch.poisson(torch.tensor(float(params["bumps_per_s"]) * duration, dtype=torch.float64),
                                      generator=generator))
        starts: List[float] = []
        for _ in range(num_bumps):
            start = _uniform(generator, 0.0, duration)
            sign = 1.0 if _uniform(generator, 0.0, 1.0) < 0.5 else -1.0
            since = (times - start).clamp(min=0.0)
            pulse = torch.where(times >= start, torch.exp(-since / float(params["bump_decay_s"]))
                                * torch.sin(2.0 * math.pi * float(params["bump_hz"]) * since), torch.zeros_like(times))
            shake[:, 3] += sign * float(params["bump_shift_frac"]) * pulse
            shake[:, 1] += sign * float(params["bump_angle_deg"]) * deg * pulse
            starts.append(round(start, 3))
        return ProfileShake(shake, None, {"vibration_hz": [low, high], "bump_times_s": sorted(starts)})
    # pan: an eased intended motion plus hand-held jitter
    kinds = list(params["kinds"])
    kind = kinds[int(torch.randint(0, len(kinds), (), generator=generator))]
    ramp = torch.linspace(0.0, 1.0, num_frames, dtype=torch.float64) if num_frames > 1 else torch.zeros(1,
                                                                                                      dtype=torch.float64)
    eased = ramp * ramp * (3.0 - 2.0 * ramp)  # smoothstep: still at both ends
    intended = torch.zeros(num_frames, 4, dtype=torch.float64)
    pan = float(params["pan_frac"])
    zoom = math.log(float(params["zoom_scale"]))
    if kind == "pan-x":
        intended[:, 2] = pan * (eased - 0.5)
    elif kind == "pan-y":
        intended[:, 3] = pan * (eased - 0.5)
    elif kind == "zoom-in":
        intended[:, 0] = zoom * eased
    else:
        intended[:, 0] = zoom * (1.0 - eased)
    return ProfileShake(_jitter(num_frames, generator, params), intended, {"kind": kind})
