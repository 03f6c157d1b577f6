"""The catalogue of the thesis's stabilisers and path filters, as a table of specs (torch-free).

Each system is a :class:`SystemSpec` row: what it plans (a path filter, a lag average, motion-vector
integration), on which motion model, and how it renders. :func:`stn_stab.systems.build_stabilizer` builds a
system from its row; the command line takes its choices from the table. Nothing parses the names.
"""

from dataclasses import dataclass
from typing import Dict, List, Literal, Optional

__all__ = ["DEFAULT_KEYFRAME_INTERVAL", "DEFAULT_LAG_MOTION", "DEFAULT_METHOD", "FILTERS", "L1_METHODS", "LAG_MOTIONS",
           "METHODS", "SYSTEMS", "SystemSpec", "system_spec"]

Planner = Literal["filter", "lag_average", "mvi", "l1"]
Model = Literal["homography", "similarity", "translation"]
Synthesis = Literal["warp", "translate"]


@dataclass(frozen=True)
class SystemSpec:
    """One stabiliser of the thesis.

    Attributes:
        name: the name users give (``--method``).
        description: one line for the help.
        planner: ``"filter"`` (Ch. 7, low-pass the accumulated path), ``"lag_average"`` (Ch. 5/6, average the
            motion to the previous n frames), ``"mvi"`` (Eq. 2.2 motion-vector integration) or ``"l1"`` (the
            L1-optimal path inside the crop budget, Grundmann et al. 2011: offline, eager only).
        model: the motion model the planner works on.
        synthesis: ``"warp"`` (homography warp) or ``"translate"`` (integer shift).
        weighting: the lag average's weights (``"mean"`` or ``"ewma"``), ``None`` for the others.
        dual: the lag average's output ii (mean of the n and n/2 averages).
        clamp_scale: clamp the correction's scale (the Ch. 5 homography systems).
    """

    name: str
    description: str
    planner: Planner
    model: Model
    synthesis: Synthesis
    weighting: Optional[Literal["mean", "ewma"]] = None
    dual: bool = False
    clamp_scale: bool = False

    @property
    def has_filter(self) -> bool:
        """Whether the system takes a path filter and level (the ``*-filter`` systems)."""
        return self.planner == "filter"

    @property
    def full_frame(self) -> bool:
        """Whether its default estimator refines the motion on the whole frame: yes for the warp systems, which
        follow rotation and zoom; no for the translation systems, where it adds motion work and no quality
        (docs/benchmarks.md)."""
        return self.synthesis == "warp"


#: every system, in the order the help lists them
SYSTEMS: Dict[str, SystemSpec] = {spec.name: spec for spec in (
    SystemSpec("homography-ma", "Ch. 5 output i: mean of the homographies to the previous n frames, scale clamp, warp",
               "lag_average", "homography", "warp", "mean", dual=False, clamp_scale=True),
    SystemSpec("homography-ma-dual", "Ch. 5 output ii: mean of the n and n/2 means, scale clamp, warp",
               "lag_average", "homography", "warp", "mean", dual=True, clamp_scale=True),
    SystemSpec("translation-ewma", "Ch. 6 output i: EWMA of the translations to the previous n frames, integer shift",
               "lag_average", "translation", "translate", "ewma", dual=False),
    SystemSpec("translation-ewma-dual", "Ch. 6 output ii: mean of the n and n/2 EWMAs, integer shift",
               "lag_average", "translation", "translate", "ewma", dual=True),
    SystemSpec("homography-filter", "Ch. 7: low-pass every homography parameter of the accumulated path, warp",
               "filter", "homography", "warp"),
    SystemSpec("translation-filter", "Ch. 7: low-pass the accumulated x/y translation, integer shift",
               "filter", "translation", "translate"),
    SystemSpec("similarity-filter", "Ch. 7 filters on a similarity path (scale, rotation, x, y): no shear, warp",
               "filter", "similarity", "warp"),
    SystemSpec("translation-mvi", "Eq. 2.2 motion-vector integration with damping, integer shift",
               "mvi", "translation", "translate"),
    SystemSpec("translation-l1", "L1-optimal x/y path inside the crop budget (Grundmann et al. 2011), integer shift",
               "l1", "translation", "translate"),
    SystemSpec("similarity-l1", "L1-optimal similarity path inside the crop budget (Grundmann et al. 2011), warp",
               "l1", "similarity", "warp"),
)}
#: method name -> one-line description
METHODS: Dict[str, str] = {name: spec.description for name, spec in SYSTEMS.items()}
#: the L1-optimal systems (stn_stab.planning.l1_optimal): not scriptable or exportable
L1_METHODS: List[str] = [name for name, spec in SYSTEMS.items() if spec.planner == "l1"]
FILTERS: List[str] = ["butterworth", "gaussian", "kalman", "fft", "moving_average", "ewma"]
#: the system used when none is given (chosen by measurement: docs/benchmarks.md)
DEFAULT_METHOD = "homography-filter"
#: how the Ch. 5/6 systems get the motion to the previous n frames (see build_stabilizer): "chained" composes
#: the keyframe-anchored lag-1 motion, with the quality of "direct" (the thesis: the network on all n pairs) on
#: our dataset at 1/n of its motion work (docs/benchmarks.md)
LAG_MOTIONS: List[str] = ["direct", "chained"]
DEFAULT_LAG_MOTION = "chained"
#: frames between the keyframes that lag-1 motion is estimated against (1: frame to frame; see
#: stn_stab.motion.keyframes and docs/benchmarks.md, "Keyframe-anchored motion"). The estimator's own default
#: (stn_stab.motion.estimator) is the same number; a test keeps them equal
DEFAULT_KEYFRAME_INTERVAL = 10


def system_spec(method: str) -> SystemSpec:
    """The row of ``method``.

    Raises:
        ValueError: not a name of :data:`SYSTEMS`.
    """
    try:
        return SYSTEMS[method]
    except KeyError:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(SYSTEMS)}") from None
