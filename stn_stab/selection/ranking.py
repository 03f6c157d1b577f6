"""Rank filter-levels by Stab (Eq. 7.1) per video and count how often each filter and level wins."""

import math
from typing import Dict, List, Sequence, Tuple

from stn_stab.selection.auto_select import DEFAULT_ALPHA
from stn_stab.selection.candidates import CandidateResult, candidate_label


def stab_score(dx: float, dy: float, en_low: float, alpha: float = DEFAULT_ALPHA) -> float:
    """Eq. 7.1, ``Stab = D_f(x) + D_f(y) + alpha / En_low``; lower is better.

    ``D_f`` are fractions of the frame size (a 1 % misplacement is 0.01) and ``En_low`` a fraction in ``(0, 1]``
    (1 for a path with all its energy in the lowest frequencies). The default ``alpha = 0.01`` gives the
    frequency term the scale of D_f: 0.01 for a perfectly smooth output path, 0.02 when only half of its energy
    is low. It is the default of :func:`stn_stab.metrics.functional.stab` too. A video without any trackable
    feature (NaN D_f) scores ``inf``.
    """
    if alpha < 0.0 or not math.isfinite(alpha):
        raise ValueError(f"alpha must be a finite number >= 0, got {alpha}")
    value = dx + dy + alpha / en_low if en_low > 0.0 else math.inf
    return value if math.isfinite(value) else math.inf


def rank_results(results: Sequence[CandidateResult],
                 alpha: float = DEFAULT_ALPHA) -> List[Tuple[CandidateResult, float]]:
    """The results of one video and system with their Stab, best (lowest) first.

    Ties keep the input order (Table 7.1's), so the ranking is deterministic.
    """
    scored = [(r, stab_score(r.dx, r.dy, r.en_low, alpha)) for r in results]
    return sorted(scored, key=lambda item: item[1])


def split_by_system(results: Sequence[CandidateResult]) -> Dict[str, List[CandidateResult]]:
    """Group a video's results by system, keeping their order."""
    groups: Dict[str, List[CandidateResult]] = {}
    for r in results:
        groups.setdefault(r.system, []).append(r)
    return groups


def find_result(results: Sequence[CandidateResult], system: str, filter_name: str, level: float) -> CandidateResult:
    """The result of ``system`` / ``filter_name`` / ``level`` (``KeyError`` when it was not swept)."""
    for r in results:
        if r.system == system and r.filter_name == filter_name and float(r.level) == float(level):
            return r
    raise KeyError(f"{system} {candidate_label(filter_name, level)} is not among the results")


class WinCounts:
    """How often each filter and each filter-level was among a video's best ``k`` (per system).

    Attributes:
        by_filter: filter name -> count.
        by_level: ``"<filter> <level>"`` label -> count.
        num_videos: videos counted.
        top_k: how many best entries per video were counted (1: the winners; the counts then sum to
            ``num_videos``).
    """

    def __init__(self, top_k: int = 1) -> None:
        if top_k < 1:
            raise ValueError(f"top_k must be >= 1, got {top_k}")
        self.top_k = top_k
        self.by_filter: Dict[str, int] = {}
        self.by_level: Dict[str, int] = {}
        self.num_videos = 0

    def add(self, ranked: Sequence[Tuple[CandidateResult, float]]) -> None:
        """Count the first ``top_k`` entries of one video's :func:`rank_results` (infinite Stab never counts)."""
        self.num_videos += 1
        for r, score in ranked[:self.top_k]:
            if not math.isfinite(score):
                continue
            self.by_filter[r.filter_name] = self.by_filter.get(r.filter_name, 0) + 1
            label = candidate_label(r.filter_name, r.level)
            self.by_level[label] = self.by_level.get(label, 0) + 1

    def as_dict(self) -> dict:
        """JSON-ready counts, most frequent first."""
        def ordered(counts: Dict[str, int]) -> Dict[str, int]:
            return dict(sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))
        return {"top_k": self.top_k, "num_videos": self.num_videos, "by_filter": ordered(self.by_filter),
                "by_level": ordered(self.by_level)}
