"""The win chart: one two-ring donut per system (inner ring: filters, outer ring: their levels), as a PNG.

It stands in for the thesis's sunburst charts (Figures 7.1 / 7.2): the arcs are how often each filter and
filter-level was among a video's best ``k`` by Stab.
"""

from typing import Dict, List, Mapping, Tuple

from stn_stab.smoothing.units import TABLE_7_1_LEVELS

_COLOURMAPS = {"butterworth": "Blues", "gaussian": "Greens", "kalman": "Oranges", "fft": "Purples"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def ring_segments(by_level: Mapping[str, int]) -> Tuple[List[Tuple[str, int]], List[Tuple[str, str, int]]]:
    """The donut's arcs from ``"<filter> <level>"`` counts, in Table 7.1 order, zero counts left out.

    Returns:
        ``(inner, outer)``: ``[(filter, count)]`` and ``[(filter, label, count)]``, each outer arc inside its
        filter's inner arc.
    """
    inner: List[Tuple[str, int]] = []
    outer: List[Tuple[str, str, int]] = []
    known = set()
    for name, levels in TABLE_7_1_LEVELS.items():
        total = 0
        for level in levels:
            label = f"{name} {float(level):g}"
            known.add(label)
            count = int(by_level.get(label, 0))
            if count > 0:
                outer.append((name, label, count))
                total += count
        if total > 0:
            inner.append((name, total))
    unknown = sorted(set(by_level) - known)
    if unknown:
        raise ValueError(f"labels outside Table 7.1: {', '.join(unknown)}")
    return inner, outer


def write_win_chart(path: str, wins: Mapping[str, Dict[str, int]], title: str = "") -> None:
    """Write one donut per system to the PNG ``path``.

    Args:
        path: the PNG file to write.
        wins: system -> ``{"<filter> <level>": count}``.
        title: figure title.
    """
    plt = _pyplot()
    systems = list(wins)
    fig, axes = plt.subplots(1, max(1, len(systems)), figsize=(6.5 * max(1, len(systems)), 6.5), squeeze=False)
    try:
        for ax, system in zip(axes[0], systems, strict=False):
            inner, outer = ring_segments(wins[system])
            ax.set_title(system)
            if not inner:
                ax.text(0.5, 0.5, "no wins", ha="center", va="center", transform=ax.transAxes)
                ax.axis("off")
                continue
            inner_colours = [plt.get_cmap(_COLOURMAPS[name])(0.75) for name, _ in inner]
            outer_colours = []
            for name, _ in inner:  # lighter to darker shades of the filter's colour, one per level
                arcs = [arc for arc in outer if arc[0] == name]
                outer_colours += [plt.get_cmap(_COLOURMAPS[name])(0.3 + 0.5 * i / len(arcs)) for i in range(len(arcs))]
            ax.pie([c for _, c in inner], radius=0.65, colors=inner_colours, startangle=90, counterclock=False,
                   labels=[f"{n}\n{c}" for n, c in inner], labeldistance=0.75,
                   wedgeprops={"width": 0.35, "edgecolor": "white"}, textprops={"fontsize": 9})
            ax.pie([c for _, _, c in outer], radius=1.0, colors=outer_colours, startangle=90,
                   counterclock=False, labels=[f"{lab.split(' ')[1]} ({c})" for _, lab, c in outer],
                   labeldistance=1.08, wedgeprops={"width": 0.35, "edgecolor": "white"}, textprops={"fontsize": 8})
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(path, dpi=100, format="png")
    finally:
        plt.close(fig)
