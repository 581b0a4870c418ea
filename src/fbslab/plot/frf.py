"""FRF figures: magnitude (dB re 1 unit, or log magnitude) and phase against frequency in Hz.

Several FRFs are overlaid per panel (truth against prediction, rigid against flexible
coupling), with a legend and an optional zoom inset around a mode. Figures are plain
:class:`matplotlib.figure.Figure` objects (Agg canvas, no GUI backend, no pyplot state), so
the module is safe in scripts, tests and notebooks alike.

Style (shared by fbslab's FRF figures): the reference (ground truth, direct full model) is a
wide light-grey band drawn first, predictions are thinner coloured lines on top (dashed for the
second method), so an exact agreement shows as a coloured line inside the grey band, and any
disagreement as a line leaving it. Colours follow :data:`PALETTE` in order.

>>> fig = frf_figure([[Curve.from_frf(truth, "A.y2", "A.y2", "direct", **TRUTH),
...                    Curve.from_frf(pred, "A.y2", "A.y2", "substructured")]])  # doctest: +SKIP
>>> save_figure(fig, "fig.png")                                                  # doctest: +SKIP
"""

from __future__ import annotations

import re
import textwrap
from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ValidationError
from ..frf import FRF, atomic_path

__all__ = [
    "Curve",
    "PALETTE",
    "TRUTH",
    "STYLE",
    "frf_unit",
    "magnitude",
    "plot_frf",
    "add_zoom_inset",
    "frf_figure",
    "save_figure",
    "savefig_once",
]

#: Line colours of successive predictions (matplotlib's tab10, colour-blind friendlier order).
PALETTE = ("tab:blue", "tab:red", "tab:green", "tab:orange", "tab:purple", "tab:brown",
           "tab:pink", "tab:olive", "tab:cyan")
#: Style of a reference curve (ground truth): a wide light band under the predictions.
TRUTH: dict[str, Any] = {"color": "0.62", "lw": 4.0, "alpha": 0.75, "zorder": 1}
#: rcParams used by every fbslab FRF figure.
STYLE: dict[str, Any] = {
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.6,
    "lines.linewidth": 1.1,
    "savefig.dpi": 130,
}
#: Default figure width (inches) of one panel column and heights of magnitude/phase rows.
PANEL_WIDTH, MAG_HEIGHT, PHASE_HEIGHT = 6.4, 3.1, 1.5
#: Widest default figure (inches): wider rows of panels share it (a report page is about
#: 10-11 in wide at 130 dpi; a 19 in figure is shrunk to illegibility in a Markdown viewer).
MAX_WIDTH = 11.0
#: Font size of the figure-level legend (points).
LEGEND_FONTSIZE = 9


@dataclass(frozen=True)
class Curve:
    """One FRF entry to draw.

    Parameters
    ----------
    freq : ndarray, shape (n,)
        Lines in Hz.
    values : ndarray, shape (n,)
        Complex FRF values (SI units of the quantity, e.g. m/N).
    label : str
        Legend entry.
    style : mapping
        matplotlib line keywords (``color``, ``ls``, ``lw``, ...).
    unit : str
        Unit of ``values`` (for the axis label), e.g. ``"m/N"``.
    phase : {"auto", "line", "dots"}
        How the phase is drawn. ``"line"``: a line, broken at each +-180 deg wrap (no vertical
        strokes). ``"dots"``: small dots, only at the lines whose magnitude is above three times
        the noise floor (:func:`noise_floor`), where the phase error is below about 14 deg.
        ``"auto"``: dots for a noisy curve (noise floor above 1e-3 of the median magnitude),
        a line otherwise.
    """

    freq: np.ndarray
    values: np.ndarray
    label: str
    style: Mapping[str, Any] = field(default_factory=dict)
    unit: str = ""
    phase: str = "auto"

    def __post_init__(self) -> None:
        f = np.asarray(self.freq, dtype=float).ravel()
        v = np.asarray(self.values, dtype=complex).ravel()
        if f.size != v.size or f.size == 0:
            raise ValidationError(f"curve {self.label!r}: {f.size} lines but {v.size} values")
        object.__setattr__(self, "freq", f)
        object.__setattr__(self, "values", v)
        object.__setattr__(self, "style", dict(self.style))
        if self.phase not in ("auto", "line", "dots"):
            raise ValidationError(f"curve {self.label!r}: phase {self.phase!r} is not auto, "
                                  "line or dots")

    @classmethod
    def from_frf(cls, frf: FRF, output: str, input: str, label: str | None = None,
                 **style: Any) -> Curve:
        """The entry ``(output, input)`` of an FRF (labels checked by the FRF)."""
        j = int(frf.output_index([output])[0])
        k = int(frf.input_index([input])[0])
        return cls(frf.freq, frf.data[:, j, k], label or f"{output}/{input}", style,
                   frf_unit(output, input, frf.quantity))


_UFF_DOF = re.compile(r"^\d+[+-](X|Y|Z|RX|RY|RZ)$")


def _dof_kind(label: str) -> str:
    """``"rot"`` for a rotation label (``theta...``, ``rx/ry/rz``), ``"tr"`` for ``x/y/z``."""
    m = _UFF_DOF.match(label)
    if m:  # universal-file label NODE+DIR: X Y Z translations, RX RY RZ rotations
        return "rot" if m.group(1).startswith("R") else "tr"
    name = label.rsplit(".", 1)[-1].lower()
    if name.startswith(("theta", "rot", "phi", "psi")) or (len(name) >= 2 and name[0] == "r"
                                                          and name[1] in "xyz"):
        return "rot"
    if name[:1] in ("x", "y", "z", "u", "v", "w"):
        return "tr"
    return "?"


def frf_unit(output: str, input: str, quantity: str = "receptance") -> str:
    """SI unit of an FRF entry from its DOF labels, e.g. ``"m/N"``, ``"rad/(N m)"``.

    Labels ending in ``theta...`` (or ``rx``, ``ry``, ``rz``) are rotations, ``x``, ``y``, ``z``
    translations, and so are universal-file labels ``103+Z`` / ``7-RX``; anything else gives
    ``"unit"``.
    """
    ko, ki = _dof_kind(output), _dof_kind(input)
    if "?" in (ko, ki):
        return "unit"
    resp = {"receptance": "", "mobility": "/s", "accelerance": "/s²"}.get(quantity)
    if resp is None:
        return "unit"
    num = ("m" if ko == "tr" else "rad") + resp
    den = "N" if ki == "tr" else "(N m)"
    return f"{num}/{den}"


def magnitude(values: Any, scale: str = "db") -> np.ndarray:
    """``20 log10 |H|`` (dB re 1 unit) for ``scale="db"``, ``|H|`` for ``scale="log"``.

    Exact zeros give ``-inf`` dB (not drawn).
    """
    a = np.abs(np.asarray(values))
    if scale == "db":
        with np.errstate(divide="ignore"):
            return 20.0 * np.log10(a)
    if scale == "log":
        return a
    raise ValidationError(f"scale: unknown {scale!r} (db or log)")


#: A curve is noisy (phase drawn as dots above the floor) when its noise floor exceeds this
#: fraction of its median magnitude; exact FRFs on fbslab's grids sit near 1e-4 and below.
NOISY_FRACTION = 1e-3


def noise_floor(values: Any) -> float:
    """Estimated standard deviation of additive complex noise on an FRF (same unit).

    From the second difference ``r_k = H_k - (H_(k-1) + H_(k+1)) / 2``: for a smooth FRF plus
    white complex noise of variance s^2 per line, ``r_k`` is noise of variance ``1.5 s^2``,
    whose modulus is Rayleigh distributed with median ``s sqrt(1.5 ln 2)``; the median is
    blind to the few lines where the FRF itself curves (resonances). Returns 0 for fewer
    than 3 lines.
    """
    v = np.asarray(values, complex).ravel()
    if v.size < 3:
        return 0.0
    r = v[1:-1] - 0.5 * (v[:-2] + v[2:])
    return float(np.median(np.abs(r)) / np.sqrt(1.5 * np.log(2.0)))


def _phase_points(c: Curve) -> tuple[np.ndarray, np.ndarray, bool]:
    """(freq, phase in deg, as_dots): dots above 3x the noise floor, or a line with NaN breaks
    at every +-180 deg wrap."""
    ph = np.angle(c.values, deg=True)
    floor = noise_floor(c.values)
    mag = np.abs(c.values)
    noisy = floor > NOISY_FRACTION * float(np.median(mag)) if mag.size else False
    if c.phase == "dots" or (c.phase == "auto" and noisy):
        keep = mag > 3.0 * floor
        return c.freq[keep], ph[keep], True
    wraps = np.flatnonzero(np.abs(np.diff(ph)) > 180.0) + 1
    return (np.insert(c.freq, wraps, np.nan), np.insert(ph, wraps, np.nan), False)


def _styled(curves: Sequence[Curve]) -> list[tuple[Curve, dict[str, Any]]]:
    out, k = [], 0
    for c in curves:
        st = dict(c.style)
        if "color" not in st and "c" not in st:
            st["color"] = PALETTE[k % len(PALETTE)]
            k += 1
        st.setdefault("zorder", 2)
        out.append((c, st))
    return out


def _ylabel(curves: Sequence[Curve], scale: str, unit: str | None) -> str:
    u = unit or next((c.unit for c in curves if c.unit), "") or "unit"
    return f"magnitude (dB re 1 {u})" if scale == "db" else f"|H| ({u})"


def plot_frf(curves: Sequence[Curve], ax_mag: Any, ax_phase: Any | None = None, *,
             scale: str = "db", unit: str | None = None, title: str | None = None,
             legend: bool = True, xlim: tuple[float, float] | None = None) -> None:
    """Draw curves on a magnitude axis and, optionally, a phase axis (degrees).

    Parameters
    ----------
    curves : sequence of Curve
    ax_mag, ax_phase : matplotlib Axes
        Magnitude axis; phase axis below it (shares x) or None.
    scale : {"db", "log"}
        ``"db"``: ``20 log10 |H|`` re 1 unit on a linear axis; ``"log"``: ``|H|`` on a log axis.
    unit : str, optional
        Unit in the magnitude label (default: from the curves).
    title : str, optional
    legend : bool
    xlim : (fmin, fmax), optional
        Hz (default: the span of the curves).
    """
    if not curves:
        raise ValidationError("plot_frf: no curve to draw")
    styled = _styled(curves)
    for c, st in styled:
        ax_mag.plot(c.freq, magnitude(c.values, scale), label=c.label, **st)
        if ax_phase is not None:
            f, ph, dots = _phase_points(c)
            if dots:
                keys = ("color", "c", "alpha", "zorder")
                ax_phase.plot(f, ph, ls="none", marker=".", ms=2.2, mew=0,
                              **{k: v for k, v in st.items() if k in keys})
            else:
                ax_phase.plot(f, ph, **st)
    if scale == "log":
        ax_mag.set_yscale("log")
    ax_mag.set_ylabel(_ylabel(curves, scale, unit))
    lo = min(float(c.freq[0]) for c in curves)
    hi = max(float(c.freq[-1]) for c in curves)
    ax_mag.set_xlim(xlim if xlim is not None else (lo, hi))
    if title:
        ax_mag.set_title(title)
    if legend:
        ax_mag.legend(loc="best", framealpha=0.85)
    bottom = ax_mag
    if ax_phase is not None:
        ax_phase.set_ylim(-190, 190)
        ax_phase.set_yticks([-180, -90, 0, 90, 180])
        ax_phase.set_ylabel("phase (deg)")
        ax_phase.set_xlim(ax_mag.get_xlim())
        ax_mag.tick_params(labelbottom=False)
        bottom = ax_phase
    bottom.set_xlabel("frequency (Hz)")


def add_zoom_inset(ax: Any, curves: Sequence[Curve], band: tuple[float, float], *,
                   scale: str = "db", bounds: Sequence[float] = (0.56, 0.52, 0.42, 0.44),
                   title: str | None = None) -> Any:
    """A zoom inset of the magnitude around a mode.

    Parameters
    ----------
    ax : matplotlib Axes
        The magnitude axis the curves were drawn on.
    curves : sequence of Curve
        Drawn again in the inset, same styles.
    band : (fmin, fmax)
        Hz, the zoomed span; the magnitude range follows the data in it.
    bounds : (x0, y0, width, height)
        Inset position in axes fractions.
    title : str, optional

    Returns
    -------
    matplotlib Axes (the inset)
    """
    lo, hi = (float(v) for v in band)
    if not hi > lo:
        raise ValidationError(f"inset band {lo:g}:{hi:g} Hz is empty or inverted")
    ins = ax.inset_axes(list(bounds))
    ymin, ymax = np.inf, -np.inf
    for c, st in _styled(curves):
        sel = (c.freq >= lo) & (c.freq <= hi)
        if not np.any(sel):
            continue
        m = magnitude(c.values[sel], scale)
        ins.plot(c.freq[sel], m, **st)
        fin = m[np.isfinite(m)] if scale == "db" else m[m > 0]
        if fin.size:
            ymin, ymax = min(ymin, float(fin.min())), max(ymax, float(fin.max()))
    ins.set_xlim(lo, hi)
    if scale == "log":
        ins.set_yscale("log")
        if np.isfinite(ymin) and ymin > 0:
            ins.set_ylim(ymin / 1.5, ymax * 1.5)
    elif np.isfinite(ymin):
        pad = 0.08 * max(ymax - ymin, 1.0)
        ins.set_ylim(ymin - pad, ymax + pad)
    ins.tick_params(labelsize=7)
    ins.grid(True, alpha=0.3)
    ins.text(0.02, 0.96, title or f"zoom {lo:.0f}-{hi:.0f} Hz", transform=ins.transAxes,
             fontsize=7, va="top", ha="left", color="0.25")
    ins.set_facecolor("white")
    ax.indicate_inset_zoom(ins, edgecolor="0.35")
    return ins


def frf_figure(
    panels: Sequence[Sequence[Curve]] | Sequence[Curve],
    *,
    titles: Sequence[str | None] | None = None,
    suptitle: str | None = None,
    scale: str = "db",
    phase: bool = True,
    units: Sequence[str | None] | None = None,
    insets: Sequence[tuple[float, float] | None] | tuple[float, float] | None = None,
    inset_bounds: Sequence[float] = (0.56, 0.52, 0.42, 0.44),
    xlim: tuple[float, float] | None = None,
    ncols: int | None = None,
    note: str | None = None,
    legend: str = "figure",
    figsize: tuple[float, float] | None = None,
):
    """A figure of FRF panels side by side, each magnitude above phase.

    Parameters
    ----------
    panels : sequence of sequences of Curve, or one sequence of Curve
        The curves overlaid in each panel.
    titles : sequence of str, optional
        One per panel, e.g. ``"(a) radial direction, A.y2/A.y2"``.
    suptitle : str, optional
    scale : {"db", "log"}
    phase : bool
        Draw the phase below each magnitude.
    units : sequence of str, optional
        Magnitude units per panel (default: from the curves).
    insets : (fmin, fmax) or sequence of those (None: no inset), optional
        Zoom inset per panel, Hz.
    inset_bounds : (x0, y0, w, h)
        Inset position in axes fractions.
    xlim : (fmin, fmax), optional
        Hz.
    ncols : int, optional
        Panel columns (default: all panels in one row, at most 2 per row).
    note : str, optional
        A small line of text under the figure (e.g. the error against the exact model).
    legend : {"figure", "axes", "none"}
        One legend under the panels (the curves of the first panel; panels are expected to
        show the same cases), one per panel, or none.
    figsize : (w, h), optional
        Inches.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib import rc_context
    from matplotlib.figure import Figure

    if panels and isinstance(panels[0], Curve):
        panels = [panels]  # type: ignore[list-item]
    panels = [list(p) for p in panels]  # type: ignore[union-attr]
    n = len(panels)
    if n == 0 or any(not p for p in panels):
        raise ValidationError("frf_figure: every panel needs at least one curve")
    if insets is not None and len(insets) == 2 and all(isinstance(v, int | float)
                                                      for v in insets):
        insets = [insets] * n  # type: ignore[list-item]
    for name, seq in (("titles", titles), ("units", units), ("insets", insets)):
        if seq is not None and len(seq) != n:
            raise ValidationError(f"frf_figure: {len(seq)} {name} for {n} panels")
    if legend not in ("figure", "axes", "none"):
        raise ValidationError(f"legend: unknown {legend!r} (figure, axes or none)")
    ncols = ncols or min(n, 2)
    nrows = -(-n // ncols)
    rows_per = 2 if phase else 1
    hr = ([MAG_HEIGHT, PHASE_HEIGHT] if phase else [MAG_HEIGHT]) * nrows
    with rc_context(STYLE):
        height = sum(hr) + (0.5 if suptitle else 0) + (0.3 if note else 0)
        fig = Figure(figsize=figsize or (min(PANEL_WIDTH * ncols, MAX_WIDTH), height),
                     layout="constrained")
        gs = fig.add_gridspec(rows_per * nrows, ncols, height_ratios=hr)
        for p, curves in enumerate(panels):
            r, c = divmod(p, ncols)
            ax_m = fig.add_subplot(gs[rows_per * r, c])
            ax_p = fig.add_subplot(gs[rows_per * r + 1, c], sharex=ax_m) if phase else None
            plot_frf(curves, ax_m, ax_p, scale=scale, unit=units[p] if units else None,
                     title=titles[p] if titles else None, xlim=xlim,
                     legend=legend == "axes")
            if p == 0 and legend == "figure":
                handles, labels = ax_m.get_legend_handles_labels()
            band = insets[p] if insets is not None else None
            if band is not None:
                add_zoom_inset(ax_m, curves, band, scale=scale, bounds=inset_bounds)
        if suptitle:
            fig.suptitle(suptitle)
        if note:  # wrapped to the figure's width (about 16 characters per inch at 8 pt)
            note = textwrap.fill(note, width=int(16 * fig.get_figwidth()))
        if legend == "figure":  # the note, if any, is the legend's title
            _figure_legend(fig, handles, labels, min(len(labels), 3 if ncols == 1 else 5), note)
        elif note:  # a figure-level x label: constrained layout keeps room for it
            fig.supxlabel(note, fontsize=7, color="0.3")
    return fig


def _figure_legend(fig: Any, handles: list, labels: list, ncol: int, note: str | None) -> Any:
    """One legend under the panels, with as many columns as fit the figure's width (measured
    with the Agg renderer): long labels wrap onto more rows instead of leaving the figure."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    renderer = canvas.get_renderer()
    while True:
        leg = fig.legend(handles, labels, loc="outside lower center", ncol=ncol,
                         framealpha=0.9, title=note, title_fontsize=LEGEND_FONTSIZE - 1,
                         fontsize=LEGEND_FONTSIZE)
        if ncol == 1 or leg.get_window_extent(renderer).width <= 0.98 * fig.bbox.width:
            break
        leg.remove()
        ncol -= 1
    if note:
        leg.get_title().set_color("0.3")
    return leg


def save_figure(fig: Any, path: str | Path, *, dpi: int | None = None) -> Path:
    """Write a figure atomically (temporary file next to ``path``, then rename).

    The format follows the suffix of ``path`` (``.png`` by default when there is none). The
    figure is drawn once (:func:`savefig_once`), under :data:`STYLE`.

    Returns
    -------
    Path of the written file.
    """
    from matplotlib import rc_context

    p = Path(path)
    fmt = p.suffix[1:].lower() or "png"
    with rc_context(STYLE), atomic_path(p, suffix=f".{fmt}") as tmp:
        savefig_once(fig, tmp, format=fmt, dpi=dpi or STYLE["savefig.dpi"])
    return p


#: zlib level of fbslab's PNGs: 3 encodes the report's figures about 1.4x faster than
#: Pillow's default 6, for files within a few percent of the size (the same pixels).
PNG_LEVEL = 3


def savefig_once(fig: Any, path: str | Path, *, format: str | None = None,
                 dpi: float | None = None) -> None:
    """``fig.savefig(path, format=format, dpi=dpi)``, the same pixels, drawn once.

    With a layout engine (``layout="constrained"``, or the placeholder ``fig.tight_layout()``
    leaves), ``savefig`` draws a figure twice: a dry run, every artist drawn to a disabled
    renderer, whose only lasting effect is the layout, and the real draw. For a PNG on an Agg
    canvas (or a figure without one) the layout engine is run here once, as the dry run
    does (at the saving dpi, before anything is drawn), then detached for the one real draw
    and given back: a fifth to a third less time per report figure saved
    (``benchmarks/figures.py``). Other formats and other canvases (a GUI's) go to
    ``savefig`` as they are.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : path-like
        The file (its suffix gives the format when ``format`` is None).
    format : str, optional
    dpi : float, optional
        Dots per inch (default: ``rcParams["savefig.dpi"]``, the figure's own for "figure").
    """
    import matplotlib as mpl

    fmt = (format or Path(path).suffix[1:] or mpl.rcParams["savefig.format"]).lower()
    if dpi is None:
        dpi = mpl.rcParams["savefig.dpi"]
        dpi = fig.dpi if dpi == "figure" else dpi
    if fmt != "png" or _agg_canvas(fig) is None:
        fig.savefig(path, format=fmt, dpi=dpi)
        return
    with _laid_out_once(fig, float(dpi)):
        fig.savefig(path, format=fmt, dpi=dpi, pil_kwargs={"compress_level": PNG_LEVEL})


def _agg_canvas(fig: Any) -> Any:
    """The figure's Agg canvas (one is attached to a figure without any), or None for any
    other canvas (a GUI's)."""
    from matplotlib.backend_bases import FigureCanvasBase
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    if type(fig.canvas) is FigureCanvasBase:
        FigureCanvasAgg(fig)
    return fig.canvas if type(fig.canvas) is FigureCanvasAgg else None


@contextmanager
def _laid_out_once(fig: Any, dpi: float):
    """The figure's layout engine run once at ``dpi`` (as ``savefig``'s dry run does), then
    detached (``None``: ``savefig`` makes no dry run) until the block ends."""
    import matplotlib as mpl

    engine = fig.get_layout_engine()
    if engine is None:
        yield
        return
    dpi0 = fig.dpi
    try:
        fig.dpi = dpi  # text is measured at the saving dpi, as in savefig's dry run
        if fig.axes:  # Figure.draw's condition for running the engine
            try:
                engine.execute(fig)
            except ValueError:  # what Figure.draw does with it
                pass
        with mpl.rc_context({"figure.autolayout": False,
                             "figure.constrained_layout.use": False}):
            fig.set_layout_engine(None)
        yield
    finally:
        fig.dpi = dpi0
        fig.set_layout_engine(engine)
