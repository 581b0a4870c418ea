"""Benchmark of ``fbslab.modal.fit`` against plain sdypy-EMA, single thread.

Cases (10-DOF grounded spring-mass network, modal damping 1.5 %, 1 % noise of each FRF's RMS,
1 Hz lines, 1-2000 Hz: 9 modes in the band):

* 8 outputs x 1 reference x 2000 lines;
* 8 outputs x 3 references x 2000 lines (combined fit: references stacked in one LSCF).

fbslab: ``fit`` (LSCF orders 1-30 via sdypy-EMA, automatic picking with per-order LSFD shape
test, output-error pole refinement, LSFD residues via sdypy-EMA get_constants). Its stages are
timed separately as well.

Baseline: plain sdypy-EMA with the true natural frequencies handed over by hand (what a human
would click): ``Model(...)``, ``get_poles()`` (orders 1-30), ``select_closest_poles(true f)``,
``get_constants()``. It needs the answer as input and inherits the LSCF damping bias and the
off-by-one of ``select_closest_poles``.

Run: ``python benchmarks/modal_fit.py`` (sets OMP_NUM_THREADS=1 before importing numpy).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import contextlib  # noqa: E402
import io  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

from fbslab import LumpedModel  # noqa: E402
from fbslab.modal import fit, lscf_poles, pick_poles  # noqa: E402
from fbslab.modal.lsfd import ema_constants, lsfd, refine_poles  # noqa: E402
from fbslab.models import spring_network  # noqa: E402
from fbslab.virtual import RelativeRMSNoise, frequency_grid, measure  # noqa: E402

REPEAT = 3


def network(n: int = 10, zeta: float = 0.015) -> LumpedModel:
    """Grounded chain of 10 masses with three cross springs; modal damping ``zeta``."""
    ks = 4e7 * (1 + 0.5 * np.sin(np.arange(n)))
    springs = [(k, k + 1, ks[k]) for k in range(n - 1)] + [(0, 5, 1e7), (2, 8, 2e7), (3, 9, 1.5e7)]
    return spring_network(np.linspace(1.0, 2.0, n), springs, ground=[(0, 2e7)],
                          damping_ratio=zeta, labels=[f"N.x{k + 1}" for k in range(n)],
                          name="net")


def best(fn, repeat=REPEAT):
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def errors(f, z, fn, zt):
    """Modes found / in band, and max relative errors over the true modes that were found."""
    f, z = np.asarray(f, float), np.asarray(z, float)
    k = np.array([np.argmin(np.abs(fn - x)) for x in f])
    ok = np.abs(f / fn[k] - 1) < 0.01
    found = f"{len(set(k[ok]))}/{fn.size}"
    if not np.any(ok):
        return found, "-", "-"
    return (found, f"{np.max(np.abs(f[ok] / fn[k[ok]] - 1)):.1e}",
            f"{np.max(np.abs(z[ok] / zt[k[ok]] - 1)):.1e}")


def baseline(frf, fn):
    from sdypy import EMA

    H = frf.data.reshape(frf.freq.size, -1).T  # references stacked as locations
    with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):  # tqdm bars
        warnings.simplefilter("ignore")
        m = EMA.Model(H, frf.freq, lower=frf.freq[0], upper=frf.freq[-1], pol_order_high=30,
                      frf_form="receptance")
        m.get_poles(show_progress=False)
        m.select_closest_poles(list(fn), f_window=20)
        m.get_constants(f_upper=m.freq[-1])
    return m.nat_freq, m.nat_xi


def stages(frf):
    """Time fbslab's stages on their own (same calls as fit)."""
    H2d = frf.data.reshape(frf.freq.size, -1)
    rms = np.sqrt(np.mean(np.abs(H2d) ** 2, axis=0))
    Hw = H2d / rms
    w = 2 * np.pi * frf.freq
    t_lscf, lp = best(lambda: lscf_poles(frf.freq, Hw, 30))
    t_pick, st = best(lambda: pick_poles(lp, frf.freq, Hw))
    p0 = np.array([c.pole for c in st.picked_clusters])
    t_ref, (p, _) = best(lambda: refine_poles(p0, w, H2d, 1 / rms, n_upper=4))
    t_lsfd, _ = best(lambda: (lsfd(p, w, H2d, n_upper=4), ema_constants(frf.freq, H2d, p)))
    return t_lscf, t_pick, t_ref, t_lsfd


def main() -> None:
    model = network()
    freq = frequency_grid(1.0, 2000.0, 1.0)
    md = model.modes()
    sel = (md.natural_frequencies_hz > 1) & (md.natural_frequencies_hz < 2000)
    fn, zt = md.natural_frequencies_hz[sel], md.damping_ratios[sel]
    outputs = [f"N.x{k}" for k in (1, 2, 3, 4, 6, 7, 8, 10)]
    cases = [("8 out x 1 ref", ["N.x1"]), ("8 out x 3 ref", ["N.x1", "N.x4", "N.x8"])]
    measure(model, freq[:50], outputs, ["N.x1"])  # warm-up (imports sdypy, matplotlib)
    fit(measure(model, freq[:400], outputs, ["N.x1"]), max_order=10)
    rows = []
    for name, inputs in cases:
        frf = measure(model, freq, outputs, inputs, noise=RelativeRMSNoise(0.01), seed=1)
        t_fit, mm = best(lambda frf=frf: fit(frf))
        t_base, (bf, bz) = best(lambda frf=frf: baseline(frf, fn))
        t_lscf, t_pick, t_ref, t_lsfd = stages(frf)
        found, ef, ez = errors(mm.frequencies_hz, mm.damping_ratios, fn, zt)
        bfound, bf_, bz_ = errors(bf, bz, fn, zt)
        rows.append((name, t_fit, t_lscf, t_pick, t_ref, t_lsfd, found, ef, ez, t_base, bfound,
                     bf_, bz_))
    print(f"modal fit benchmark, OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}, best of {REPEAT}, "
          f"1 % noise, {freq.size} lines, {fn.size} modes in band")
    hdr = (f"{'case':<15}{'fbslab fit':>11}{'LSCF':>7}{'pick':>7}{'refine':>8}{'LSFD':>7}"
           f"{'modes':>7}{'f err':>9}{'zeta err':>10} | {'sdypy':>7}{'modes':>7}{'f err':>9}"
           f"{'zeta err':>10}")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(f"{r[0]:<15}{r[1]:>10.3f}s{r[2]:>6.3f}s{r[3]:>6.3f}s{r[4]:>7.3f}s{r[5]:>6.3f}s"
              f"{r[6]:>7}{r[7]:>9}{r[8]:>10} | {r[9]:>6.3f}s{r[10]:>7}{r[11]:>9}{r[12]:>10}")
    print("fbslab: automatic (no frequencies given); sdypy: Model + get_poles(30) + "
          "select_closest_poles(the true frequencies) + get_constants.")
    print("errors: max relative over the true modes found (within 1 %); LSCF/pick/refine/LSFD: "
          "fbslab's stages timed alone.")


if __name__ == "__main__":
    main()
