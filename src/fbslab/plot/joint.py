"""Joint-identification figures: the identified ``Re Z_J`` and ``Im Z_J / omega`` against Hz.

One column per DOF pair (the diagonal of a full joint matrix). Top: the stiffness part
``Re Z_J`` (log axis when the lines are positive, which they are for a spring); bottom: the
damping part ``Im Z_J / omega`` (the viscous damping ``c`` for ``Z_J = k + i omega c``), on a
linear axis clipped to the central lines so that noise-dominated lines do not hide the fit.
Markers are the direct line-by-line estimates (coloured: used by the fit, grey: outside the
reliable lines; triangles on an axis edge stand for the points beyond it, with their
count); the solid line is the identified model, dashed the direct fit, and the wide
grey band the truth when given.

>>> fig = joint_figure(est, truth=reducer.interface(coupling="kramer")[1])   # doctest: +SKIP
>>> save_figure(fig, "joint.png")                                              # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ValidationError

try:  # shared fbslab figure style, if the FRF figure module provides it
    from .frf import PALETTE, STYLE, TRUTH, save_figure
except ImportError:  # pragma: no cover - fallback when plot.frf is unavailable
    PALETTE = ("tab:blue", "tab:red", "tab:green", "tab:orange")
    TRUTH = {"color": "0.62", "lw": 4.0, "alpha": 0.75, "zorder": 1}
    STYLE = {"font.size": 9, "axes.grid": True, "grid.alpha": 0.3, "savefig.dpi": 130}

    def save_figure(fig: Any, path: str | Path, *, dpi: int | None = None) -> Path:
        from ..frf import atomic_path

        p = Path(path)
        fmt = p.suffix[1:].lower() or "png"
        with atomic_path(p, suffix=f".{fmt}") as tmp:
            fig.savefig(tmp, format=fmt, dpi=dpi or 130)
        return p

__all__ = ["joint_figure", "plot_joint", "save_figure"]


def _truth_values(truth: Any, n: int) -> dict[str, np.ndarray] | None:
    if truth is None:
        return None
    if isinstance(truth, Mapping):
        out = {q: np.asarray(v, float).reshape(-1) for q, v in truth.items()}
    else:
        items = list(truth)
        if len(items) != n:
            raise ValidationError(f"truth: {len(items)} joints for {n} pairs")
        out = {q: np.array([float(getattr(j, q, 0.0)) for j in items]) for q in ("k", "c", "m")}
    for q, v in out.items():
        if v.size != n:
            raise ValidationError(f"truth[{q!r}]: {v.size} values for {n} pairs")
    return out


def _units(label: str) -> tuple[str, str]:
    if "theta" in label:
        return "N m/rad", "N m s/rad"
    return "N/m", "N s/m"


def _diag(x: np.ndarray, full: bool) -> np.ndarray:
    return np.diag(x) if full else x



def _mark_clipped(ax, f: np.ndarray, y: np.ndarray) -> None:
    """Mark the points outside the axis' y-limits as small triangles on its edges (pointing
    out) with their count, instead of dropping them silently."""
    lo, hi = ax.get_ylim()
    for mask, edge, marker, where in ((y > hi, hi, "^", "above"), (y < lo, lo, "v", "below")):
        if mask.any():
            ax.plot(f[mask], np.full(int(mask.sum()), edge), marker, ms=3.5, color="0.35",
                    clip_on=False, zorder=5, ls="none")
            ax.annotate(f"{int(mask.sum())} points {where} the axis",
                        (0.99, 0.93 if where == "above" else 0.07), xycoords="axes fraction",
                        ha="right", va="top" if where == "above" else "bottom", fontsize=7,
                        color="0.25", zorder=6,
                        bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "0.7", "alpha": 0.9})

def joint_figure(est: Any, truth: Any = None, *, title: str | None = None,
                 figsize: tuple[float, float] | None = None):
    """Figure of an identified joint (module docstring).

    Parameters
    ----------
    est : JointEstimate
        From :func:`fbslab.joint.identify_joint`.
    truth : sequence of Joint, or mapping, optional
        True joints (one per pair, e.g. ``reducer.interface(...)[1]``) or ``{"k": [...],
        "c": [...]}``.
    title : str, optional
    figsize : (width, height) in inches, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib import rc_context
    from matplotlib.figure import Figure

    n = len(est.pairs)
    tv = _truth_values(truth, n)
    f = est.freq
    w = 2 * np.pi * f
    idx = np.arange(n)
    Zd = est.Z[:, idx, idx]
    used = est.weights[:, idx, idx] > 0
    Zfit = est.impedance()[:, idx, idx]
    # the direct fit's model, for comparison with the forward fit
    direct = type(est)(est.pairs, est.direct_method, est.model, est.full, est.direct_values,
                       est.direct_std, est.freq, est.Z, est.Z_var, est.weights, est.cond,
                       est.band, est.direct_method, est.direct_values, est.direct_std, {})
    Zdir = direct.impedance()[:, idx, idx]
    with rc_context(STYLE):
        fig = Figure(figsize=figsize or (4.2 * n, 6.0), layout="constrained")
        axes = fig.subplots(2, n, squeeze=False, sharex=True)
        for k, (a, b) in enumerate(est.pairs):
            ku, cu = _units(a + b)
            top, bot = axes[0, k], axes[1, k]
            re = Zd[:, k].real
            with np.errstate(divide="ignore", invalid="ignore"):
                im_w = Zd[:, k].imag / w
            # ---- top: Re Z_J
            positive = np.isfinite(re) & (re > 0)
            logy = positive[used[:, k]].mean() > 0.9 if used[:, k].any() else False
            if tv is not None:
                kt = tv["k"][k] - w**2 * tv.get("m", np.zeros(n))[k]
                top.plot(f, np.broadcast_to(kt, f.shape), label="truth", **TRUTH)
            sel_u = used[:, k] & (positive if logy else np.isfinite(re))
            sel_x = ~used[:, k] & (positive if logy else np.isfinite(re))
            top.plot(f[sel_x], re[sel_x], ".", ms=2, color="0.75", label="direct, not used")
            top.plot(f[sel_u], re[sel_u], ".", ms=2.5, color=PALETTE[0],
                     label=f"direct ({est.direct_method}), per line")
            top.plot(f, Zfit[:, k].real, "-", color=PALETTE[1], lw=1.5,
                     label=f"identified ({est.method})")
            # drawn over the identified line (they often coincide): dashes let both show
            top.plot(f, Zdir[:, k].real, ls=(0, (4, 3)), color=PALETTE[2], lw=1.4, zorder=4,
                     label="direct fit")
            if logy:
                top.set_yscale("log")
            vals = np.concatenate([re[sel_u], Zfit[:, k].real])
            if vals.size and not logy:
                lo, hi = np.percentile(vals, [2, 98])
                pad = 0.2 * (hi - lo + abs(hi) * 1e-3)
                top.set_ylim(lo - pad, hi + pad)
                _mark_clipped(top, f[sel_u], re[sel_u])
            elif vals.size:
                good = vals[vals > 0]
                lo, hi = np.percentile(good, [1, 99])
                top.set_ylim(lo / 3, hi * 3)
            kk = _diag(est.values["k"], est.full)[k]
            ks = _diag(est.std["k"], est.full)[k]
            ident = getattr(est, "identifiable", None)
            if ident is not None and not bool(ident[k]):
                head = f"{a} = {b}: k NOT IDENTIFIABLE\n(k = {kk:.3g}; see JOINT.json reason)"
            else:
                head = f"{a} = {b}\nk = {kk:.5g} ± {ks:.2g} {ku}"
            if tv is not None:
                head += f" (true {tv['k'][k]:.5g})"
            if ident is not None and not bool(ident[k]):
                top.set_title(head, color="tab:red")
            else:
                top.set_title(head)
            top.set_ylabel(f"Re $Z_J$ [{ku}]")
            # ---- bottom: Im Z_J / omega
            if tv is not None:
                ct = tv.get("c", np.zeros(n))[k]
                bot.plot(f, np.broadcast_to(ct, f.shape), label="truth", **TRUTH)
            fin = np.isfinite(im_w)
            bot.plot(f[fin & ~used[:, k]], im_w[fin & ~used[:, k]], ".", ms=2, color="0.75")
            bot.plot(f[fin & used[:, k]], im_w[fin & used[:, k]], ".", ms=2.5, color=PALETTE[0])
            bot.plot(f, Zfit[:, k].imag / w, "-", color=PALETTE[1], lw=1.5)
            bot.plot(f, Zdir[:, k].imag / w, ls=(0, (4, 3)), color=PALETTE[2], lw=1.4, zorder=4)
            core = im_w[fin & used[:, k]]
            ref = np.concatenate([Zfit[:, k].imag / w, Zdir[:, k].imag / w]
                                 + ([np.atleast_1d(tv["c"][k])] if tv is not None and "c" in tv
                                    else []))
            if core.size:
                lo, hi = np.percentile(core, [10, 90])
                lo, hi = min(lo, ref.min()), max(hi, ref.max())
                pad = 0.25 * (hi - lo) + 1e-3 * abs(hi)
                bot.set_ylim(lo - pad, hi + pad)
                _mark_clipped(bot, f[fin & used[:, k]], core)
            if "c" in est.values:
                cc = _diag(est.values["c"], est.full)[k]
                cs = _diag(est.std["c"], est.full)[k]
                sub = f"c = {cc:.4g} ± {cs:.2g} {cu}"
                if tv is not None and "c" in tv:
                    sub += f" (true {tv['c'][k]:.4g})"
            else:
                ee = _diag(est.values["eta"], est.full)[k]
                es = _diag(est.std["eta"], est.full)[k]
                sub = f"eta = {ee:.4g} ± {es:.2g}"
            bot.set_title(sub)
            bot.set_ylabel(f"Im $Z_J$ / ω [{cu}]")
            bot.set_xlabel("frequency [Hz]")
        axes[0, 0].legend(loc="best", markerscale=3)
        fig.suptitle(title or f"joint identification: {est.method} ({est.model}), band "
                     f"{est.band[0]:g}-{est.band[1]:g} Hz")
    return fig


def plot_joint(est: Any, path: str | Path, truth: Any = None, **kwargs: Any) -> Path:
    """:func:`joint_figure` written atomically to ``path`` (PNG unless the suffix says
    otherwise); returns the path."""
    return save_figure(joint_figure(est, truth, **kwargs), path)
