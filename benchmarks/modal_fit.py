"""Benchmark of ``fbslab.modal.fit`` against sdypy-EMA, single thread, and the acceptance cases
of issue 11 (hard modal identification), all against exact lumped-model poles.

Part 1, speed (two synthesised files, 1 % noise of each FRF's RMS):

* 12 outputs x 1 input x 15000 lines, accelerance (20-DOF seeded random network, modal
  damping 1 %);
* 60 outputs x 3 inputs x 8000 lines, receptance (60-DOF seeded random network, modal damping
  1 %, band up to 1.1 x its 20th natural frequency).

fbslab: ``fit(frf, max_order=N)`` (pLSCF with several references, sdypy-EMA's LSCF with one;
automatic picking, refinement, LSFD). sdypy-EMA: ``Model(...)`` with the references stacked
as locations, ``get_poles(N)`` and ``get_constants`` at the true frequencies (handed over via
``select_closest_poles``: what a human clicks), the same N.

Part 2, acceptance (``--accept``): close pairs, heavy damping, 30 modes in band, 5 % noise,
pure noise; found/spurious modes, worst errors on the modes with peak SNR >= 10, and the
ratio ||measured - truth|| / ||regenerated - truth||; for the 10 % damping rows, the Cramér-Rao
bound (:mod:`fbslab.modal.crb`) of every mode missed or outside the target.

Run: ``python benchmarks/modal_fit.py [--repeat N] [--accept] [--coverage] [--householder]``
(``--repeat N``: N alternating fbslab / sdypy-EMA timings per file; sets
OMP_NUM_THREADS=1 first; ``--coverage``: the standard errors of the fitted poles over 100
noise seeds). ``--householder`` factors the shared LSFD / variable-projection basis by Householder QR
(the code before h9, ``numpy.linalg.qr``) instead of CholeskyQR2
(:func:`fbslab.modal.varpro.orthonormal_factor`): the before/after comparison on one machine.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import contextlib  # noqa: E402
import io  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

from fbslab import FRF  # noqa: E402
from fbslab.errors import FitError  # noqa: E402
from fbslab.modal import fit  # noqa: E402
from fbslab.modal._cases import dense_network, modal_damping, twin_chains  # noqa: E402
from fbslab.models import LumpedModel, random_network  # noqa: E402
from fbslab.virtual import RelativeRMSNoise, frequency_grid, measure  # noqa: E402


def network(n: int, zeta: float, seed: int) -> LumpedModel:
    base = random_network(n, seed=seed)
    return LumpedModel(base.labels, base.M, base.K, modal_damping(base.M, base.K, zeta),
                       name=f"net{n}")


def sdypy_fit(frf: FRF, order: int, fn: np.ndarray):
    from sdypy import EMA

    H = frf.data.reshape(frf.freq.size, -1).T
    with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("ignore")
        m = EMA.Model(H, frf.freq, lower=frf.freq[0], upper=frf.freq[-1], pol_order_high=order,
                      frf_form=frf.quantity)
        m.get_poles(show_progress=False)
        m.select_closest_poles(list(fn), f_window=max(1.0, 0.01 * float(np.median(fn))))
        m.get_constants(f_upper=m.freq[-1])
    return np.asarray(m.nat_freq), np.asarray(m.nat_xi)


def score(f, z, fn, zt, tol=0.01):
    """(found/in band, spurious, max |df|/f, max |dzeta|/zeta) with a 1 % match window."""
    f, z = np.asarray(f, float), np.asarray(z, float)
    if f.size == 0:
        return f"0/{fn.size}", 0, np.nan, np.nan
    k = np.array([np.argmin(np.abs(f - x)) for x in fn])
    ok = np.abs(f[k] / fn - 1) < tol
    spurious = f.size - len(set(k[ok]))
    return (f"{len(set(k[ok]))}/{fn.size}", spurious,
            float(np.max(np.abs(f[k[ok]] / fn[ok] - 1))) if ok.any() else np.nan,
            float(np.max(np.abs(z[k[ok]] / zt[ok] - 1))) if ok.any() else np.nan)


def speed(repeat: int = 1) -> None:
    cases = []
    m1 = network(20, 0.01, 3)
    f1 = m1.modes().natural_frequencies_hz
    freq1 = np.linspace(0, 1.1 * f1.max(), 15001)[1:]
    df = freq1[1] - freq1[0]
    freq1 = df * np.arange(1, 15001)
    cases.append(("12 x 1 x 15000 accel", m1, freq1, m1.labels[:12], [m1.labels[0]],
                  "accelerance"))
    m2 = network(60, 0.01, 4)
    f2 = m2.modes().natural_frequencies_hz
    fmax = 1.1 * f2[19]
    freq2 = (fmax / 8000) * np.arange(1, 8001)
    cases.append(("60 x 3 x 8000 recep", m2, freq2, m2.labels, [m2.labels[k] for k in (0, 20, 40)],
                  "receptance"))
    with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("ignore")
        from sdypy import EMA  # noqa: F401 - imported before any timing (3-5 s, matplotlib):
        # fbslab's fit calls sdypy-EMA's get_constants, so the first fit paid for it before
    print(f"modal fit speed, OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}, 1 % noise, one run;"
          " times: wall / CPU (process_time) in s")
    print(f"{'case':<22}{'order':>6}{'fbslab':>12}{'modes':>8}{'spur':>5}{'f err':>9}"
          f"{'z err':>9} | {'sdypy':>11}{'modes':>8}{'f err':>9}{'z err':>9}")
    for name, m, freq, outs, ins, q in cases:
        frf = measure(m, freq, outs, ins, noise=RelativeRMSNoise(0.01), seed=1, quantity=q)
        md = m.modes()
        sel = md.natural_frequencies_hz < freq[-1]
        fn, zt = md.natural_frequencies_hz[sel], md.damping_ratios[sel]
        for _ in range(repeat):  # alternating timings (not lines)
            t, c = time.perf_counter(), time.process_time()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                mm = fit(frf)
            t_f, c_f = time.perf_counter() - t, time.process_time() - c
            order = int(mm.info.max_order)
            a = score(mm.frequencies_hz, mm.damping_ratios, fn, zt)
            t, c = time.perf_counter(), time.process_time()
            bf, bz = sdypy_fit(frf, order, fn)
            t_s, c_s = time.perf_counter() - t, time.process_time() - c
            b = score(bf, bz, fn, zt)
            print(f"{name:<22}{order:>6}{t_f:>6.1f}/{c_f:<5.1f}{a[0]:>8}{a[1]:>5}{a[2]:>9.1e}"
                  f"{a[3]:>9.1e} | {t_s:>5.1f}/{c_s:<5.1f}{b[0]:>8}{b[2]:>9.1e}{b[3]:>9.1e}",
                  flush=True)
        ref = (mm.info.refinement or {})
        fs = mm.natural_frequencies_std_hz / mm.natural_frequencies_hz  # NaN: not trusted
        zs = mm.damping_ratios_std / mm.damping_ratios
        print(f"{'':<22}refinement: {ref.get('nfev')} evaluations, passes "
              f"{[(p['nfev'], p['stop']) for p in ref.get('passes', [])]}; median relative "
              f"std: f {np.nanmedian(fs) if np.isfinite(fs).any() else np.nan:.1e}, zeta "
              f"{np.nanmedian(zs) if np.isfinite(zs).any() else np.nan:.1e}", flush=True)
    print("sdypy-EMA is given the true frequencies (select_closest_poles); fbslab is not.")


def coverage(n_seeds: int = 100) -> None:
    """Coverage of the standard errors of ``fit`` (fbslab.modal.uncertainty): a 3-DOF chain,
    1 % noise, one reference, ``n_seeds`` noise seeds; share of the true f_n and zeta within
    2 std (95.4 % if the standard errors are right) and the RMS of the z-scores (1)."""
    from fbslab.modal._cases import true_poles
    from fbslab.models import spring_network

    base = spring_network([1.0, 1.3, 0.8], [(0, 1, 2e6), (1, 2, 3e6)], ground=[(0, 1e6)])
    m = LumpedModel(base.labels, base.M, base.K, modal_damping(base.M, base.K, 0.01))
    lam = true_poles(m)
    fn, zt = np.abs(lam) / (2 * np.pi), -lam.real / np.abs(lam)
    freq = frequency_grid(1.0, 1.3 * fn.max(), 0.5)
    zs, t = [], time.perf_counter()
    for seed in range(n_seeds):
        frf = measure(m, freq, m.labels, [m.labels[0]], noise=RelativeRMSNoise(0.01), seed=seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mm = fit(frf)
        if mm.n_modes != fn.size:
            continue
        zs.append(np.concatenate([(mm.natural_frequencies_hz - fn) / mm.natural_frequencies_std_hz,
                                  (mm.damping_ratios - zt) / mm.damping_ratios_std]))
    z = np.array(zs)
    ok = np.isfinite(z)
    print(f"std coverage, {len(zs)}/{n_seeds} fits with 3 modes, {z.size} z-scores "
          f"({int((~ok).sum())} NaN): within 2 std {np.mean(np.abs(z[ok]) < 2):.3f} "
          f"(f {np.mean(np.abs(z[:, :3]) < 2):.3f}, zeta {np.mean(np.abs(z[:, 3:]) < 2):.3f}), "
          f"RMS z {np.sqrt(np.mean(z[ok] ** 2)):.3f}; {time.perf_counter() - t:.0f} s")


def peak_snr(model, frf, level):
    """Per true mode: max over the FRFs of |H_exact(f_r)| / noise std (level * RMS)."""
    md = model.modes()
    exact = model.frf(frf.freq, frf.outputs, frf.inputs, quantity=frf.quantity).data
    sig = level * np.sqrt(np.mean(np.abs(exact) ** 2, axis=0))
    fn = md.natural_frequencies_hz
    k = np.clip(np.searchsorted(frf.freq, fn), 0, frf.freq.size - 1)
    return np.max(np.abs(exact[k]) / sig[None], axis=(1, 2)), exact


def edge_bound_note(name, model, frf, mm, level, snr, f_tol=5e-3, z_tol=0.15) -> list[str]:
    """Cramér-Rao bound (:mod:`fbslab.modal.crb`) at the exact poles and residues, for each
    mode of peak SNR >= 10 that ``mm`` misses or gets outside (``f_tol``, ``z_tol``): the
    smallest standard errors of any unbiased estimator of the pole-residue model with no
    residual term and rank-one residues (shape x participation: the lowest bound), with free
    residues (what LSFD fits), and with free residues and the fit's residual terms (mass
    line, stiffness polynomial of order 3); the chance that an efficient (unbiased, Gaussian,
    at the bound) estimator falls within the target is ``erf(tol / (std sqrt 2))``, printed at
    the lowest bound and at the free-residue one."""
    from math import erf

    from fbslab.modal._cases import true_poles
    from fbslab.modal.crb import pole_crb
    from fbslab.modal.lsfd import lsfd

    lam = true_poles(model)
    fn, zt = np.abs(lam) / (2 * np.pi), -lam.real / np.abs(lam)
    exact = model.frf(frf.freq, frf.outputs, frf.inputs, quantity=frf.quantity).data
    H2d = exact.reshape(frf.freq.size, -1)
    omega = 2 * np.pi * frf.freq
    R = lsfd(lam, omega, H2d, frf.quantity, False, 0)[0]  # exact residues (to round-off)
    v = RelativeRMSNoise(level).variance(exact).reshape(frf.freq.size, -1)[0]
    shape = (len(frf.outputs), len(frf.inputs))
    bounds = [pole_crb(lam, R, omega, v, frf.quantity, lo, nu, shape=sh) for lo, nu, sh in
              ((False, 0, shape), (False, 0, None), (True, 4, None))]
    out = []
    for k in np.flatnonzero(snr >= 10):
        j = int(np.argmin(np.abs(mm.frequencies_hz - fn[k]))) if mm.n_modes else -1
        df = mm.frequencies_hz[j] / fn[k] - 1 if j >= 0 else np.inf
        dz = mm.damping_ratios[j] / zt[k] - 1 if j >= 0 else np.inf
        if abs(df) < 0.01 and abs(df) <= f_tol and abs(dz) <= z_tol:
            continue
        got = (f"found {mm.frequencies_hz[j]:.2f} Hz / {100 * mm.damping_ratios[j]:.2f} %"
               if abs(df) < 0.01 else "missed")
        sf = [b.frequency_std_hz[k] / fn[k] for b in bounds]
        sz = [b.damping_std[k] / zt[k] for b in bounds]
        out.append(f"  {name}: {fn[k]:.2f} Hz ({got}): CRB std f {sf[0]:.2%} / {sf[1]:.2%} / "
                   f"{sf[2]:.2%}, zeta {sz[0]:.1%} / {sz[1]:.1%} / {sz[2]:.1%} (rank-one "
                   "residues / free residues / the fit's model); an efficient estimator at the "
                   f"lowest bound meets |f err| <= {f_tol:.1%} with probability "
                   f"{erf(f_tol / sf[0] / 2**0.5):.2f} ({erf(f_tol / sf[1] / 2**0.5):.2f} with "
                   f"free residues), |zeta err| <= {z_tol:.0%} with "
                   f"{erf(z_tol / sz[0] / 2**0.5):.2f} ({erf(z_tol / sz[1] / 2**0.5):.2f})")
    return out


def accept() -> None:
    rows = []
    notes = []
    tw = twin_chains(3, 0.005, 0.005)
    f_tw = frequency_grid(1.0, 600.0, 0.25)
    heavy = dense_network(10, 0.10, seed=5)
    dense = dense_network(30, 0.01, seed=7)
    cases = [
        ("pairs 0.5 %, 2 refs, 1 %", tw, f_tw, ["L.x1", "R.x1"], 0.01),
        ("pairs 0.5 %, 1 ref, 1 %", tw, f_tw, ["L.x1"], 0.01),
        ("pairs 0.5 %, 2 refs, 5 %", tw, f_tw, ["L.x1", "R.x1"], 0.05),
        ("zeta 10 %, 2 refs, 1 %", heavy, None, [heavy.labels[0], heavy.labels[5]], 0.01),
        ("zeta 10 %, 2 refs, 1 %, arc", heavy, None, [heavy.labels[0], heavy.labels[5]], 0.01,
         "arc"),  # the bilinear pLSCF (fbslab.modal.arc): not forced real at the band edge
        ("30 modes, 3 refs, 1 %", dense, None, [dense.labels[k] for k in (0, 10, 20)], 0.01),
        ("30 modes, 3 refs, 5 %", dense, None, [dense.labels[k] for k in (0, 10, 20)], 0.05),
    ]
    for name, m, freq, ins, level, *est in cases:
        if freq is None:
            fmax = 1.1 * m.modes().natural_frequencies_hz.max()
            freq = (fmax / 4000) * np.arange(1, 4001)
        frf = measure(m, freq, m.labels, ins, noise=RelativeRMSNoise(level), seed=3)
        snr, exact = peak_snr(m, frf, level)
        md = m.modes()
        fn, zt = md.natural_frequencies_hz, md.damping_ratios
        t = time.perf_counter()
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            mm = fit(frf, estimator=est[0] if est else "auto")
        t = time.perf_counter() - t
        strong = snr >= 10
        a = score(mm.frequencies_hz, mm.damping_ratios, fn[strong], zt[strong])
        spur = mm.n_modes - len({int(np.argmin(np.abs(fn - x))) for x in mm.frequencies_hz
                                 if np.min(np.abs(fn / x - 1)) < 0.01})
        reg = mm.regenerate(frf.freq, frf.outputs, frf.inputs, quantity=frf.quantity).data
        gain = np.linalg.norm(frf.data - exact) / np.linalg.norm(reg - exact)
        rows.append((name, a[0], spur, a[2], a[3], gain, len(mm.info.unresolved),
                     len(w), t))
        if name.startswith("zeta 10 %"):  # the bound of the modes not within the target
            notes += edge_bound_note(name, m, frf, mm, level, snr)
    rng = np.random.default_rng(0)
    fq = frequency_grid(1.0, 1000.0, 1.0)
    for n_in in (1, 3):
        H = rng.standard_normal((fq.size, 4, n_in)) + 1j * rng.standard_normal((fq.size, 4, n_in))
        frf = FRF(fq, H, [f"o{k}" for k in range(4)], [f"i{k}" for k in range(n_in)])
        try:
            n = fit(frf).n_modes
        except FitError:
            n = 0
        rows.append((f"pure noise, {n_in} ref", "-", n, np.nan, np.nan, np.nan, 0, 0, 0.0))
    print(f"{'case':<28}{'found':>7}{'spur':>5}{'f err':>9}{'z err':>9}{'gain':>7}{'unres':>6}"
          f"{'warn':>5}{'time':>7}")
    for r in rows:
        print(f"{r[0]:<28}{r[1]:>7}{r[2]:>5}{r[3]:>9.1e}{r[4]:>9.1e}{r[5]:>7.1f}{r[6]:>6}"
              f"{r[7]:>5}{r[8]:>6.1f}s", flush=True)
    print("found: modes with peak SNR >= 10 found (1 % window); errors over those; spur: "
          "reported modes matching no true mode; gain: ||meas - truth|| / ||regen - truth||; "
          "unres: bands warned as unresolved.")
    if notes:
        print("Cramér-Rao bound at the exact poles of the modes missed or outside the target "
              "(fbslab.modal.crb):")
        print("\n".join(notes))


if __name__ == "__main__":
    if "--householder" in sys.argv:
        import fbslab.modal.lsfd as _lsfd

        _lsfd.orthonormal_factor = lambda P: (*np.linalg.qr(P), "householder")
    if "--accept" in sys.argv:
        accept()
    elif "--coverage" in sys.argv:  # coverage of the fitted poles' standard errors
        coverage()
    else:
        # --repeat N: N alternating fbslab / sdypy-EMA timings per file (the machine's speed
        # drifts; a ratio is read from pairs run one after the other)
        k = sys.argv.index("--repeat") if "--repeat" in sys.argv else -1
        speed(int(sys.argv[k + 1]) if k >= 0 else 1)
