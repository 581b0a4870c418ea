"""Stabilisation chart of an automatic modal fit.

Poles of every LSCF model order (y: order, x: frequency in Hz) over the summed FRF magnitude
in dB (right axis), with their stability status between successive orders, the clusters that
were taken as modes (red lines) and those that were rejected (grey dotted lines).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["plot_stabilisation", "label_positions"]

# status code -> (label, marker, colour, size, filled)
_STYLE = {
    0: ("new / unstable", ".", "0.65", 20, True),
    1: ("stable frequency", "x", "tab:blue", 22, True),
    2: ("stable frequency + damping", "d", "tab:orange", 22, False),
    3: ("stable frequency + shape", "^", "tab:purple", 22, False),
    4: ("stable (frequency, damping, shape)", "+", "tab:green", 55, True),
}


#: Smallest distance between two mode labels, as a fraction of the axis width (a rotated
#: two-line label at 7 pt is about 0.03 of the 10-inch chart wide, with some air).
LABEL_GAP = 0.036


def label_positions(f: np.ndarray, x0: float, x1: float, gap: float = LABEL_GAP) -> np.ndarray:
    """Label positions (data units) near ``f`` with at least ``gap * (x1 - x0)`` between
    neighbours, inside ``[x0, x1]`` as far as they fit (order kept).

    The sorted positions are pushed right from the left neighbour, then the whole run that
    overflows the right edge is pushed back left, then every run of touching labels is
    centred on its modes; the least-squares placement of ordered points with a minimum gap.
    """
    if f.size == 0:
        return f
    order = np.argsort(f)
    d = gap * (x1 - x0)
    x = f[order].astype(float)
    # isotonic-style placement: minimise sum (p - x)^2 subject to p_{k+1} - p_k >= d:
    # with q_k = p_k - k d the constraint is q nondecreasing (pool adjacent violators)
    y = x - d * np.arange(x.size)
    blocks: list[list[float]] = []  # [mean, weight]
    for v in y:  # labels (few), not lines
        blocks.append([float(v), 1.0])
        while len(blocks) > 1 and blocks[-2][0] > blocks[-1][0]:
            m2, w2 = blocks.pop()
            m1, w1 = blocks.pop()
            blocks.append([(m1 * w1 + m2 * w2) / (w1 + w2), w1 + w2])
    q = np.concatenate([np.full(int(w), m) for m, w in blocks])
    p = q + d * np.arange(x.size)
    lo, hi = x0 + 0.5 * d, x1 - 0.5 * d
    if p[-1] > hi:
        p = p - (p[-1] - hi)
    if p[0] < lo:
        p = p + (lo - p[0])
    out = np.empty_like(p)
    out[order] = p
    return out


def plot_stabilisation(result: Any, ax: Any | None = None, title: str | None = None):
    """Draw the stabilisation chart.

    Parameters
    ----------
    result : StabilisationResult or ModalModel
        A :class:`fbslab.modal.StabilisationResult`, or a fitted
        :class:`fbslab.modal.ModalModel` (its ``.stabilisation`` is used).
    ax : matplotlib Axes, optional
        Axes to draw on; a new figure (``matplotlib.figure.Figure``, no GUI backend) is made
        otherwise.
    title : str, optional

    Returns
    -------
    matplotlib Axes
        The order axis; ``ax.figure.savefig(path)`` writes the chart.
    """
    from ..modal.picker import StabilisationResult

    stab = getattr(result, "stabilisation", result)
    if not isinstance(stab, StabilisationResult):
        raise TypeError(f"plot_stabilisation: expected a StabilisationResult or a ModalModel, "
                        f"got {type(result).__name__}")
    if ax is None:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(10, 6.5), layout="constrained")
        ax = fig.add_subplot()
    f = stab.frequency_hz
    for code, (label, marker, colour, size, filled) in _STYLE.items():
        sel = stab.status == code
        if not np.any(sel):
            continue
        kw = {"c": colour} if filled else {"facecolors": "none", "edgecolors": colour}
        ax.scatter(f[sel], stab.order[sel], marker=marker, s=size, linewidths=1.0,
                   label=f"{label} ({int(sel.sum())})", zorder=3, **kw)
    first = True
    for c in stab.clusters:
        if c.accepted:
            continue
        ax.axvline(c.frequency_hz, color="0.5", ls=":", lw=1.0, zorder=1,
                   label="rejected cluster" if first else None)
        first = False
    # Fitted (refined) values when a ModalModel is given, cluster medians (LSCF) otherwise.
    if hasattr(result, "frequencies_hz") and len(result.frequencies_hz) == len(stab.picked):
        marks = list(zip(result.frequencies_hz, result.damping_ratios))
        what = "picked mode (fitted f, \u03b6)"
    else:
        marks = [(c.frequency_hz, c.damping_ratio) for c in stab.picked_clusters]
        what = "picked mode (cluster median)"
    x0, x1 = float(stab.freq[0]), float(stab.freq[-1])
    for k, (fk, _) in enumerate(marks):
        ax.axvline(fk, color="tab:red", ls="--", lw=1.0, zorder=2,
                   label=what if k == 0 else None)
    # labels above the chart, pushed apart so that they never overlap (leader lines to the
    # modes): at least LABEL_GAP of the axis width between neighbours
    pos = label_positions(np.array([m[0] for m in marks], float), x0, x1)
    for (fk, zk), xl in zip(marks, pos):
        ax.annotate(f"{fk:.5g} Hz\n\u03b6={100 * zk:.3g}%", (fk, stab.max_order + 1),
                    xytext=(xl, stab.max_order + 1 + 0.06 * (stab.max_order + 1)),
                    textcoords="data", fontsize=7, color="tab:red", rotation=90,
                    va="bottom", ha="center", annotation_clip=False,
                    arrowprops={"arrowstyle": "-", "color": "tab:red", "lw": 0.5})
    ax.set_xlim(stab.freq[0], stab.freq[-1])
    ax.set_ylim(0, stab.max_order + 1)
    ax.set_xlabel("Frequency [Hz]")
    ax.set_ylabel("Model order (pole pairs)")
    ax.grid(True, alpha=0.3)
    ax2 = ax.twinx()
    mif = np.maximum(stab.mif, 1e-300)
    ax2.plot(stab.freq, 20 * np.log10(mif / mif.max()), color="k", lw=0.8, alpha=0.7,
             label="\u03a3 |H| / RMS (right axis)", zorder=0)
    ax2.set_ylabel("Summed FRF magnitude [dB re max]")
    ax.set_zorder(ax2.get_zorder() + 1)
    ax.patch.set_visible(False)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3,
              fontsize=7, frameon=False)
    n_picked = len(stab.picked)
    ax.set_title(title or f"Stabilisation chart: {n_picked} mode(s) picked, "
                 f"clusters need >= {stab.min_orders} orders", fontsize=10, pad=62)
    return ax
