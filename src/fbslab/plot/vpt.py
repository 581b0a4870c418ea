"""Virtual point figures: the sensor and impact layout of each hub, and the consistency per line.

* :func:`layout_figure` -- one panel per hub, to scale (mm): the flange circle, the shaft axis
  (the virtual point), each sensor (square) with its measured in-plane axes as arrows, each
  impact as an arrow ending on its point in the direction of the force; the as-tested
  positions (when given) as small grey markers;
* :func:`consistency_figure` -- one column per hub: top, the normalised residuals ``eps`` of the
  sensors and of the impacts per line (overall thick, per channel thin) on a log axis;
  bottom, the residual power over its noise expectation ``chi`` with the threshold (when the
  noise is known), else van der Seijs' ``1 - rho``.

>>> fig = layout_figure([hubA, hubB], [layA, layB])     # doctest: +SKIP
>>> save_figure(fig, "vpt_layout.png")                   # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..vpt.geometry import Hub, Layout
from ..vpt.transform import CHI_THRESHOLD, Consistency
from .frf import PALETTE, STYLE, save_figure

__all__ = ["layout_figure", "consistency_figure", "save_figure"]


def layout_figure(hubs: Sequence[Hub], layouts: Sequence[Layout],
                  true_layouts: Sequence[Layout] | None = None) -> Any:
    """Sensor and impact layout of each hub, to scale (module docstring)."""
    import matplotlib.pyplot as plt
    from matplotlib import rc_context

    hubs, layouts = list(hubs), list(layouts)
    with rc_context(STYLE):
        fig, axes = plt.subplots(1, len(hubs), figsize=(5.2 * len(hubs), 5.6), squeeze=False,
                                 layout="constrained")
        for k, (hub, lay) in enumerate(zip(hubs, layouts)):
            ax = axes[0, k]
            R = hub.radius * 1e3
            t = np.linspace(0, 2 * np.pi, 361)
            ax.plot(R * np.cos(t), R * np.sin(t), color="0.35", lw=1.5, label="flange")
            ax.fill(R * np.cos(t), R * np.sin(t), color="0.93", zorder=0)
            ax.plot(0, 0, "+", color="k", ms=12, mew=1.5, label="virtual point (shaft axis)")
            L = 0.22 * R  # arrow length, mm
            first = True
            for s in lay.sensors:
                p = s.position * 1e3
                ax.plot(p[0], p[1], "s", color=PALETTE[0], ms=8, zorder=4,
                        label="sensor (arrows: measured axes)" if first else None)
                rr = float(np.hypot(p[0], p[1]))
                inward = -p[:2] / rr if rr > 0 else np.array([0.0, -1.0])
                q = p[:2] + 0.22 * R * inward  # label towards the axis, clear of the rim
                ax.annotate(s.name, (q[0], q[1]), ha="center", va="center",
                            color=PALETTE[0], fontsize=8, weight="bold")
                for a in s.in_plane:
                    e = s.axes[a]
                    ax.annotate("", xy=(p[0] + L * e[0], p[1] + L * e[1]), xytext=(p[0], p[1]),
                                arrowprops={"arrowstyle": "-|>", "color": PALETTE[0], "lw": 1.2})
                first = False
            first = True
            for i in lay.impacts:
                p, d = i.position * 1e3, i.direction
                ax.annotate("", xy=(p[0], p[1]), xytext=(p[0] - 1.3 * L * d[0], p[1] - 1.3 * L * d[1]),
                            arrowprops={"arrowstyle": "-|>", "color": PALETTE[1], "lw": 1.4})
                ax.plot(p[0], p[1], "o", color=PALETTE[1], ms=4, zorder=4,
                        label="impact (force direction)" if first else None)
                off = -1.3 * L * d[:2]
                ax.annotate(i.name, (p[0] + off[0], p[1] + off[1]), textcoords="offset points",
                            xytext=(-4, -11), color=PALETTE[1], fontsize=7)
                first = False
            if true_layouts is not None:
                tl = list(true_layouts)[k]
                ps = np.array([s.position for s in tl.sensors]) * 1e3
                pi = np.array([i.position for i in tl.impacts]) * 1e3
                ax.plot(ps[:, 0], ps[:, 1], "x", color="0.3", ms=5, label="as tested")
                ax.plot(pi[:, 0], pi[:, 1], "x", color="0.3", ms=5)
            lim = 1.45 * R
            ax.set_xlim(-lim, lim)
            ax.set_ylim(-lim, lim)
            ax.set_aspect("equal")
            ax.set_xlabel("x (mm)")
            ax.set_ylabel("y (mm)")
            n_ch = len(lay.channel_labels(hub))
            ax.set_title(f"hub {hub.name} ({', '.join(hub.dofs)})\n{len(lay.sensors)} sensors, "
                         f"{n_ch} channels, {len(lay.impacts)} impacts", fontsize=9)
        handles, labels = axes[0, 0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=8,
                   frameon=False)
    return fig


def consistency_figure(consistency: Mapping[str, Mapping[str, Consistency]],
                       thresholds: Mapping[str, Mapping[str, float]] | None = None) -> Any:
    """Sensor and impact consistency per line for each hub (module docstring).

    Parameters
    ----------
    consistency : mapping
        hub -> {"sensor": Consistency, "impact": Consistency} (``VPTResult.consistency``).
    thresholds : mapping, optional
        hub -> {"sensor": eps, "impact": eps} (``VPTResult.thresholds``), drawn when the noise
        is unknown.
    """
    import matplotlib.pyplot as plt
    from matplotlib import rc_context

    hubs = list(consistency)
    with rc_context(STYLE):
        fig, axes = plt.subplots(2, len(hubs), figsize=(6.0 * len(hubs), 6.4), squeeze=False,
                                 sharex=True)
        for k, hub in enumerate(hubs):
            top, bot = axes[0, k], axes[1, k]
            for j, kind in enumerate(("sensor", "impact")):
                c = consistency[hub][kind]
                col = PALETTE[j]
                tiny = 1e-17
                for s in range(c.eps_specific.shape[1]):
                    top.semilogy(c.freq, np.maximum(c.eps_specific[:, s], tiny), color=col,
                                 lw=0.5, alpha=0.35)
                top.semilogy(c.freq, np.maximum(c.eps, tiny), color=col, lw=1.6,
                             label=f"{kind}s (overall; thin: each {'channel' if j == 0 else 'impact'})")
                if c.chi is not None:
                    bot.semilogy(c.freq, np.maximum(c.chi, tiny), color=col, lw=1.2,
                                 label=f"{kind}s, band {c.chi_band:.2f}")
                else:
                    bot.semilogy(c.freq, np.maximum(1 - c.rho, tiny), color=col, lw=1.2,
                                 label=f"{kind}s")
                    if thresholds is not None:
                        top.axhline(thresholds[hub][kind], color=col, ls=":", lw=1.0)
            top.set_title(f"hub {hub}: residual outside the rigid virtual point", fontsize=9)
            top.set_ylabel("normalised residual  ε = ‖u − ũ‖/‖u‖")
            top.legend(fontsize=7, loc="upper left")
            if consistency[hub]["sensor"].chi is not None:
                bot.axhline(CHI_THRESHOLD, color="k", ls="--", lw=1.0,
                            label=f"threshold (band) {CHI_THRESHOLD}")
                bot.axhline(1.0, color="0.5", ls=":", lw=1.0, label="noise only")
                bot.set_ylabel("χ = residual power / noise expectation")
            else:
                bot.set_ylabel("1 − ρ (van der Seijs' consistency)")
            bot.set_xlabel("frequency (Hz)")
            bot.legend(fontsize=7, loc="upper left")
        fig.tight_layout()
    return fig
