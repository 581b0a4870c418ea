"""Saving figures drawn once (:func:`fbslab.plot.frf.savefig_once`, behind ``save_figure``):
the same pixels as matplotlib's ``savefig``, one draw instead of two, the figure given back as
it was. Small figures at a low dpi, so that each test takes well under a second."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from fbslab.plot.frf import STYLE, Curve, frf_figure, save_figure, savefig_once

DPI = 50


def _frf():
    """Constrained layout, two panels (magnitude over phase), figure legend with a note, a
    zoom inset, a suptitle: the report's FRF figures in small."""
    f = np.linspace(100.0, 900.0, 120)
    h = 1.0 / (400.0**2 - f**2 + 20j * f)
    rng = np.random.default_rng(3)
    noisy = h + 1e-7 * (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size))
    panels = [[Curve(f, noisy, "measured"), Curve(f, h, "truth", unit="m/N")]] * 2
    return frf_figure(panels, titles=["(a) A.y2/A.y2", "(b) A.y2/A.x1"], suptitle="subsystem A",
                      insets=(350.0, 450.0), note="FRAC min 0.99; a note under the legend")


def _constrained_no_canvas():
    """``Figure(layout="constrained")`` without a canvas, a twin axis and a legend under the
    axes (the stabilisation chart's build)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.0, 3.0), layout="constrained")
    ax = fig.add_subplot()
    x = np.linspace(0.0, 10.0, 50)
    ax.scatter(x, np.sin(x), label="poles")
    ax2 = ax.twinx()
    ax2.plot(x, 20 * np.log10(1.1 + np.cos(x)), color="k", label="sum (right axis)")
    ax.set_title("a chart", pad=20)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.15), ncol=2)
    return fig


def _tight_log():
    """pyplot, shared x, log axes, ``fig.tight_layout()`` (which leaves a placeholder layout
    engine: savefig still makes its dry run): the virtual point's consistency figure."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(4.0, 4.0), sharex=True)
    f = np.linspace(100.0, 3500.0, 300)
    for ax, p in zip(axes, (1.0, 3.0)):
        ax.semilogy(f, 1e-12 * f**p, label=f"f^{p:g}")
        ax.set_ylabel("ε (log)")
        ax.legend(loc="upper left")
    axes[1].set_xlabel("frequency (Hz)")
    fig.tight_layout()
    return fig


def _plain():
    """A figure with no layout engine at all."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(3.0, 2.0))
    fig.add_subplot().plot([0, 1, 2], [1, 3, 2])
    return fig


BUILDS = {"frf": _frf, "constrained": _constrained_no_canvas, "tight": _tight_log,
          "plain": _plain}


def _pixels(path):
    with Image.open(path) as im:
        return np.asarray(im.convert("RGBA"))


def _draws(fig):
    n = [0]
    fig.canvas.mpl_connect("draw_event", lambda event: n.__setitem__(0, n[0] + 1))
    return n


def _close(*figs):
    import matplotlib.pyplot as plt

    for fig in figs:
        plt.close(fig)


@pytest.mark.parametrize("name", list(BUILDS))
def test_savefig_once_gives_the_pixels_of_savefig_in_one_draw(name, tmp_path):
    from matplotlib import rc_context

    build = BUILDS[name]
    with rc_context(STYLE):  # both figures built and saved alike (each fresh: no state shared)
        ref, fig = build(), build()
        n_ref, n = _draws(ref), _draws(fig)
        ref.savefig(tmp_path / "ref.png", dpi=DPI)
        savefig_once(fig, tmp_path / "once.png", dpi=DPI)
    a, b = _pixels(tmp_path / "ref.png"), _pixels(tmp_path / "once.png")
    assert a.shape == b.shape
    np.testing.assert_array_equal(a, b)
    has_engine = ref.get_layout_engine() is not None
    assert (n_ref[0], n[0]) == ((2, 1) if has_engine else (1, 1))
    _close(ref, fig)


def test_the_figure_is_given_back_as_it_was(tmp_path):
    from matplotlib import rc_context

    with rc_context(STYLE):
        ref, fig = _constrained_no_canvas(), _constrained_no_canvas()
        engine, dpi = fig.get_layout_engine(), fig.dpi
        for k in range(2):  # savefig's second save differs from its first (constrained
            # layout starts from the positions it left): so does this one, alike
            ref.savefig(tmp_path / f"ref{k}.png", dpi=DPI)
            savefig_once(fig, tmp_path / f"once{k}.png", dpi=DPI)
            assert fig.get_layout_engine() is engine and fig.dpi == dpi
            np.testing.assert_array_equal(_pixels(tmp_path / f"ref{k}.png"),
                                          _pixels(tmp_path / f"once{k}.png"))
        # the comparison above can tell a laid-out figure from one that is not
        bare = _constrained_no_canvas()
        bare.set_layout_engine(None)
        bare.savefig(tmp_path / "bare.png", dpi=DPI)
    assert not np.array_equal(_pixels(tmp_path / "once0.png"), _pixels(tmp_path / "bare.png"))


def test_a_failed_save_gives_the_layout_engine_back(tmp_path):
    fig = _constrained_no_canvas()
    engine = fig.get_layout_engine()
    with pytest.raises(OSError):
        savefig_once(fig, tmp_path / "missing" / "f.png", dpi=DPI)
    assert fig.get_layout_engine() is engine


@pytest.mark.parametrize("suffix, head", [(".svg", b"<?xml"), (".pdf", b"%PDF")])
def test_other_formats_go_to_savefig(suffix, head, tmp_path):
    fig = _constrained_no_canvas()
    n = _draws(fig)
    path = save_figure(fig, tmp_path / f"f{suffix}")
    assert path.read_bytes().startswith(head)
    assert n[0] == 2  # savefig's dry run and its draw: not the Agg path
