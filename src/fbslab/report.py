"""The Markdown report of the main job: headline figures against their targets, tables and
figures (truth against prediction at every step)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .pipeline import RunResult

#: Maps the final path of an output to the path to write it to (``OutputSet.path``).
PathFor = Callable[[Path], Path]

__all__ = ["TARGETS", "write_report", "budget_table"]

#: Headline targets of the main job (issue 6): key -> (comparison, bound, description).
TARGETS: dict[str, tuple[str, float, str]] = {
    "coupling_error_noise_free": ("<", 1e-9, "noise-free coupling, max relative error vs direct"),
    "natural_frequency_error_max_pct": ("<=", 0.5,
                                        "coupled natural frequencies, max abs error (%)"),
    "frac_min": (">=", 0.99, "FRAC of every coupled FRF, minimum"),
    "joint_k_error_max_pct": ("<=", 5.0, "identified joint stiffness, max abs error (%)"),
}


def _ok(key: str, value: float | None) -> str:
    if value is None or not np.isfinite(value):
        return "n/a"
    op, bound, _ = TARGETS[key]
    good = {"<": value < bound, "<=": value <= bound, ">=": value >= bound}[op]
    return "met" if good else "**missed**"


def _fmt(x: Any, spec: str = ".4g") -> str:
    if x is None:
        return "–"
    if isinstance(x, float | np.floating):
        return "–" if not np.isfinite(x) else format(float(x), spec)
    return str(x)


def _table(rows: Sequence[Mapping[str, Any]], columns: Sequence[tuple[str, str, str]]) -> str:
    head = "| " + " | ".join(c[1] for c in columns) + " |"
    sep = "|" + "|".join("---" for _ in columns) + "|"
    body = ["| " + " | ".join(_fmt(r.get(c[0]), c[2]) for c in columns) + " |" for r in rows]
    return "\n".join([head, sep, *body])


def _figures(outdir: Path, result: RunResult, path_for: PathFor) -> dict[str, str]:
    """Draw the figures and save each to ``path_for(outdir/figures/NAME.png)``; returns
    name -> path relative to ``outdir``."""
    import matplotlib.pyplot as plt

    from .plot.frf import Curve, frf_figure, save_figure
    from .plot.stabilisation import plot_stabilisation

    summary = result.summary
    nz = summary["config"]["noise"]
    noise_text = f"{nz['level'] * 100:g} % noise" if nz["level"] else "no noise"
    paths: dict[str, str] = {}

    def save(fig: Any, name: str) -> None:
        save_figure(fig, path_for(outdir / "figures" / f"{name}.png"))
        plt.close(fig)
        paths[name] = f"figures/{name}.png"

    truth_style = {"color": "black", "lw": 1.6}
    meas_style = {"color": "tab:gray", "lw": 0.6, "alpha": 0.8}
    fit_style = {"color": "tab:red", "lw": 1.0, "ls": "--"}
    for name, dofs in (("A", (("A.y2", "A.y2"), ("A.theta22", "A.theta22"))),
                       ("B", (("B.y3", "B.y3"), ("B.theta31", "B.theta31")))):
        sub = result.subsystems[name]
        meas, regen, truth = sub.measured, sub.fitted, sub.exact
        panels = []
        titles = []
        for o, i in dofs:
            how = " by virtual point" if sub.vpt is not None and o in _hub_dofs(result) else ""
            curves = [Curve.from_frf(meas, o, i, f"measured{how} ({noise_text})", **meas_style)]
            if truth is not None:
                curves.append(Curve.from_frf(truth, o, i, "truth (exact)", **truth_style))
            curves.append(Curve.from_frf(regen, o, i, "fitted modal model", **fit_style))
            panels.append(curves)
            titles.append(f"subsystem {name}: {o}/{i}")
        fig = frf_figure(panels, titles=titles,
                         suptitle=f"Subsystem {name}: virtual measurement and modal fit")
        save(fig, f"subsystem_{name}")
        ax = plot_stabilisation(sub.model, title=f"Stabilisation chart, subsystem {name}")
        save(ax.figure, f"stabilisation_{name}")

    for c, d in result.coupled.items():
        panels, titles = [], []
        for o, i, what in (("A.y2", "A.x1", "radial, second bearing"),
                           ("A.theta22", "A.theta11", "torsional, coupling (A side)"),
                           ("B.y4", "A.x1", "radial, stage-2 wheel")):
            curves = []
            if d.raw is not None:
                curves.append(Curve.from_frf(d.raw, o, i, "coupled from raw noisy FRFs",
                                             **meas_style))
            curves += [
                Curve.from_frf(d.truth, o, i, "truth (full model)", **truth_style),
                Curve.from_frf(d.fitted, o, i, "coupled from fitted models", **fit_style),
            ]
            panels.append(curves)
            titles.append(f"{what}: {o}/{i}")
        row = summary["coupling"][c]
        note = (f"FRAC min {row['frac_min']:.4f}; natural frequencies within "
                f"{row['natural_frequency_error_max_pct']:.3f} %; noise-free coupling error "
                f"{row['noise_free_error']:.1e}")
        fig = frf_figure(panels, titles=titles, ncols=3, note=note,
                         suptitle=f"Coupled prediction, {c} coupling, against the full model")
        save(fig, f"coupled_{c}")
    vpts = {n: sub.vpt for n, sub in result.subsystems.items() if sub.vpt is not None}
    if vpts:
        from .plot.vpt import consistency_figure, layout_figure

        vs = result.setup.vpt
        names = sorted(vpts)
        save(layout_figure([vs.hubs[n] for n in names], [vs.layouts[n] for n in names],
                           true_layouts=[vpts[n].true_layouts[n] for n in names]), "vpt_layout")
        cons = {n: vpts[n].consistency[n] for n in names}
        thr = {n: vpts[n].thresholds[n] for n in names}
        save(consistency_figure(cons, thr), "vpt_consistency")
    if result.joint is not None:
        from .plot.joint import joint_figure

        title = "Identified joint against the truth"
        geo = result.joint.summary.get("geometric_uncertainty")
        if geo:  # the panels' error bars are the identification's own (noise)
            k0 = result.joint.summary["pairs"][0]
            mounts = " and mounts" if k0.get("k_std_mounts") is not None else ""
            title += (f"\npanels: noise-only error bars\n"
                      f"with the stated geometry{mounts}: k ± {k0['k_std']:.3g}")
        fig = joint_figure(result.joint.estimate, result.joint.truth, title=title)
        save(fig, "joint")
    return paths


def _hub_dofs(result: RunResult) -> set[str]:
    """The DOFs reconstructed by the virtual point (empty when measured directly)."""
    vs = result.setup.vpt
    return set() if vs is None else {d for h in vs.hubs.values() for d in h.dofs}


def _pct(rows: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> list[dict[str, Any]]:
    """Copies of ``rows`` with the fractions under ``keys`` in percent."""
    return [{**r, **{k: 100 * r[k] for k in keys if r.get(k) is not None}} for r in rows]


def _bench_text(e: Mapping[str, Any]) -> str:
    """One line describing a bench (BenchErrors.to_dict())."""
    return (f"sensors {e['sensor_position_std'] * 1e3:g} mm, "
            f"{np.degrees(e['sensor_orientation_std']):.3g}°; impacts "
            f"{e['impact_position_std'] * 1e3:g} mm, {np.degrees(e['impact_direction_std']):.3g}°; "
            f"sensor mass {'on' if e['mass_loading'] else 'off'}; local mounts "
            + (f"{e['flexibility_hz'] / 1e3:g} kHz ± {e['flexibility_scatter']:.0%}"
               if e.get("flexibility_hz") else "rigid"))


_ROTATIONS_TEXT = {"direct": "measured directly",
                   "virtual point": "reconstructed by the virtual point transformation"}

_SOURCE_TEXT = {"sensor_position": "sensor position", "sensor_orientation": "sensor orientation",
                "impact_position": "impact position", "impact_direction": "impact direction",
                "flexibility": "sensor mounts (scatter about the corrected nominal)", "noise": "noise",
                "all": "**all together**"}


def _mark(value: float | None, key: str, spec: str) -> str:
    """The value, bold when it breaks its target (TARGETS)."""
    if value is None or not np.isfinite(value):
        return "–"
    text = format(float(value), spec)
    return text if _ok(key, value) == "met" else f"**{text}**"


def budget_table(summary: Mapping[str, Any]) -> str:
    """The VPT error budget of a run's summary as a Markdown table ("" if none)."""
    eb = summary.get("measurement", {}).get("error_budget")
    if not eb:
        return ""
    head = ("| bench | error source | coupled f shift, max % | FRAC min | FRAC min, kramer | "
            "k error % | path |")
    out = [head, "|---|---|---|---|---|---|---|"]
    f_key, k_key = "natural_frequency_error_max_pct", "joint_k_error_max_pct"

    def kmark(v: float | None) -> str:
        if v is None or not np.isfinite(v):
            return "–"
        text = f"{v:+.3f}"
        return text if _ok(k_key, abs(v)) == "met" else f"**{text}**"

    for r in eb["rows"]:
        src = _SOURCE_TEXT.get(r["source"], r["source"])
        out.append(f"| {r['bench']} | {src}{' (as above)' if r.get('same_as_above') else ''} | "
                   f"{_mark(r['f_shift_max_pct'], f_key, '.3f')} | "
                   f"{_mark(r['frac_min'], 'frac_min', '.4f')} | "
                   f"{_fmt(r.get('frac_min_kramer'), '.4f')} | {kmark(r['k_error_pct'])} | "
                   f"{r['path']} |")
    pairs = summary.get("joint", {}).get("pairs", [])
    k = pairs[0] if pairs else {}
    kz = f" (z {k['k_z']:+.2f})" if "k_z" in k else ""
    name = next(iter(eb["benches"]), "default")
    out.append(f"| {name} | **the run itself**: all + noise, fitted | "
               f"{_mark(summary[f_key], f_key, '.3f')} (fitted poles) | "
               f"{_mark(summary['frac_min'], 'frac_min', '.4f')} | "
               f"{_fmt(summary['coupling'].get('kramer', {}).get('frac_min'), '.4f')} | "
               f"{kmark(k.get('k_error_pct'))}{kz} | full |")
    return "\n".join(out)


def _vpt_section(result: RunResult, figs: Mapping[str, str]) -> list[str]:
    """The report's virtual-point section: bench, layout, consistency, error budget."""
    summary = result.summary
    meas = summary.get("measurement", {})
    vp = meas.get("virtual_point")
    if not vp:
        return []
    vs = result.setup.vpt
    errors = vs.errors.to_dict()
    lines = [
        "",
        "## Virtual point: the hub DOFs from sensors and impacts",
        "",
        "The hub DOFs (A.x2, A.y2, A.theta22 / B.x3, B.y3, B.theta31) are not measured as "
        "such: they are reconstructed by the virtual point transformation (de Klerk, Rixen, "
        "Voormeeren 2008; van der Seijs et al. 2013) from the sensor channels and impacts on "
        f"each hub (fbslab/data/vpt.toml, `[vpt]`). Bench: {_bench_text(errors)}; "
        f"{summary['config']['noise']['level'] * 100:g} % channel noise; the known sensor masses "
        f"{'decoupled' if vs.decouple_sensor_mass else 'left on'}.",
        "",
        f"![layout]({figs['vpt_layout']})",
        "",
        "Consistency: the part of the channels (sensors) or impacts the rigid interface modes "
        "cannot explain, per line (figure) and over the band (table). `chi` is that residual's "
        "power over the noise it should have (1 when only noise; a hub is flagged above the "
        "threshold): geometry errors and local flexibility raise it.",
        "",
        "| hub | kind | chi (band) | threshold | consistent | cond |",
        "|---|---|---|---|---|---|",
    ]
    for per in vp.values():
        for h2, kinds in per.items():
            for kind, c in kinds.items():
                lines.append(f"| {h2} | {kind} | {_fmt(c.get('chi_band'))} | "
                             f"{_fmt(c.get('chi_threshold'))} | "
                             f"{'yes' if c.get('consistent') else '**no**'} | "
                             f"{_fmt(c.get('cond'))} |")
    lines += ["", f"![consistency]({figs['vpt_consistency']})", ""]
    eb = meas.get("error_budget")
    if eb:
        benches = "; ".join(f"**{n}**: {_bench_text(e)}" for n, e in eb["benches"].items())
        lines += [
            "### Error budget",
            "",
            f"Each bench error alone, then all together, for the benches {benches}. Each row "
            "is the chain without noise and without the modal fit (noise-free data need none), "
            "with the run's seeds (the same drawn errors): the reconstructed subsystem FRFs are "
            "coupled through every coupling model; `coupled f shift` is the largest shift of a "
            "coupled natural frequency (peak of a mode indicator on ±0.6 % windows around each "
            "true mode, against the same indicator of the truth), `FRAC min` the worst FRAC "
            "over every coupled FRF of every coupling, `k error` the Kramer joint's k identified "
            "from the VPT-measured assembly (the run's method, the run's noise level as its "
            "weights). `path`: `maps` = geometric errors alone act as constant 3×3 maps on the "
            "exact FRFs (no model solved again), `bench` = the bench model measured again. "
            "The sensor masses alone are not a row: they are decoupled exactly (to round-off). "
            "Noise alone is not a row either (it needs the modal fit, the run's dearest step): "
            "the last row is the run itself (noise and fit included), and "
            "`[measurement] rotations = \"direct\"` gives the noise-only chain. Bold: a target missed "
            f"(f ≤ 0.5 %, FRAC ≥ 0.99, |k| ≤ 5 %). Computed in {eb['runtime_s']:.1f} s.",
            "",
            budget_table(summary),
            "",
        ]
    return lines


def write_report(outdir: str | Path, result: RunResult, path_for: PathFor | None = None) -> Path:
    """Write the report ``outdir/report.md`` and its figures ``outdir/figures/*.png``.

    Parameters
    ----------
    outdir : the output folder named in the report
    result : what :func:`fbslab.pipeline.compute` returned
    path_for : where to write each file given its final path (``OutputSet.path`` of
        :func:`fbslab._outputs.staged_outputs`); default: the final path itself

    Returns
    -------
    The report's final path, ``outdir/report.md``.
    """
    outdir = Path(outdir)
    if path_for is None:
        def path_for(p: Path) -> Path:
            p.parent.mkdir(parents=True, exist_ok=True)
            return p
    summary = result.summary
    sub_rows = _pct([s.row for s in result.subsystems.values()],
                    ("rms_error_measured", "rms_error_fitted"))
    cmp_rows = _pct([d.row for d in result.coupled.values()], ("rms_error", "rms_error_raw"))
    figs = _figures(outdir, result, path_for)
    joint = summary.get("joint") or {}
    k_err = [abs(p["k_error_pct"]) for p in joint.get("pairs", [])]
    heads = {
        "coupling_error_noise_free": summary["coupling_error_noise_free"],
        "natural_frequency_error_max_pct": summary["natural_frequency_error_max_pct"],
        "frac_min": summary["frac_min"],
        "joint_k_error_max_pct": max(k_err) if k_err else None,
    }
    cfg = summary["config"]
    lines = [
        "# fbslab run: virtual test of the two-stage spur-gear reducer",
        "",
        f"{summary['n_lines']} lines, {summary['band_hz'][0]:g}–{summary['band_hz'][1]:g} Hz; "
        f"noise {cfg['noise']['level'] * 100:g} % ({cfg['noise']['kind']}, of each FRF's RMS), "
        f"seeds {cfg['seeds']}; computed in {summary['runtime_s']:.1f} s (before this report).",
        "Every prediction below is compared with the exact FRFs of the full model (direct "
        "inversion of the assembled 15/16-DOF reducer).",
        "",
        "## Headline",
        "",
        "| figure | value | target | |",
        "|---|---|---|---|",
    ]
    for key, value in heads.items():
        op, bound, desc = TARGETS[key]
        lines.append(f"| {desc} | {_fmt(value)} | {op} {bound:g} | {_ok(key, value)} |")
    if summary.get("modes_missed"):
        lines.append("")
        lines.append(f"Coupled modes in band not found by the modal fit of the prediction: "
                     f"{summary['modes_missed']} (see the tables below).")
    lines += _vpt_section(result, figs)
    lines += [
        "",
        "## 1. Subsystems: virtual measurement and modal fit",
        "",
        "Each subsystem is measured at all 8 DOFs for the excitations "
        f"A: {', '.join(cfg['measurement']['A_inputs'])}; "
        f"B: {', '.join(cfg['measurement']['B_inputs'])} (hub DOFs: "
        f"{_ROTATIONS_TEXT.get(cfg['measurement'].get('rotations', 'direct'))}); "
        "the modes are fitted to all references at once (LSCF poles from sdypy-EMA, fbslab's "
        "automatic stabilisation picker, output-error pole refinement, LSFD residues with a lower "
        "residual for the free torsional rigid-body mode and an upper residual for the 34 kHz "
        "coupling-half mode).",
        "",
        _table(sub_rows, [
            ("subsystem", "subsystem", ""), ("modes_in_band", "modes in band", "d"),
            ("modes_found", "found", "d"), ("spurious", "spurious", "d"),
            ("max_frequency_error_pct", "max f error %", ".3g"),
            ("max_damping_error_pct", "max ζ error %", ".3g"),
            ("rms_error_measured", "RMS error %, measured", ".3g"),
            ("rms_error_fitted", "RMS error %, fitted", ".3g"),
            ("denoising_gain", "gain", ".1f"),
        ]),
        "",
        "RMS errors (%) are relative to the RMS of the exact FRFs over every entry and line; "
        "gain = measured / fitted error.",
        "",
    ]
    for name in ("A", "B"):
        lines += [f"![subsystem {name}]({figs[f'subsystem_{name}']})", "",
                  f"![stabilisation {name}]({figs[f'stabilisation_{name}']})", ""]
    lines += [
        "## 2. Coupling (LM-FBS) against the full model",
        "",
        "The fitted subsystem models are regenerated at the measured lines and coupled through "
        "each coupling model; `noise-free error` couples the exact subsystem FRFs instead "
        "(the method's own error). FRAC is computed per FRF entry (16 outputs × "
        f"{len(cfg['measurement']['coupled_inputs'])} inputs); `raw` couples the noisy FRFs "
        "directly, without the modal fit. RMS errors (%) are over every entry and line, "
        "relative to the truth's RMS; they are dominated by the peaks of the lightly damped "
        "coupled modes. `max cond` is the largest 2-norm condition number, over the lines, of "
        "the interface matrix `B Y Bᵀ + Y_J` that LM-FBS inverts (fitted subsystems; exactly 1 "
        "for a single interface DOF, as the rigid and Kramer couplings' torsional one): near 1 "
        "the interface problem amplifies no error; a large value (> 1e6) means the interface "
        "forces are poorly determined by the subsystem FRFs.",
        "",
        _table(cmp_rows, [
            ("coupling", "coupling", ""), ("noise_free_error", "noise-free error", ".1e"),
            ("frac_min", "FRAC min (fitted)", ".4f"), ("frac_min_raw", "FRAC min (raw)", ".3f"),
            ("rms_error", "RMS error % (fitted)", ".3g"),
            ("rms_error_raw", "RMS error % (raw)", ".3g"),
            ("modes_in_band", "modes in band", "d"), ("modes_found", "found", "d"),
            ("natural_frequency_error_max_pct", "max f error %", ".3f"),
            ("max_condition_number", "max cond", ".3g"),
        ]),
        "",
    ]
    for c, d in result.coupled.items():
        rows = d.frequency_table.to_dict(orient="records")
        lines += [f"### {c}", "", _table(rows, [
            ("truth_hz", "truth (Hz)", ".2f"), ("coupled_hz", "predicted (Hz)", ".2f"),
            ("difference_pct", "difference %", ".4f"), ("status", "", "")]), "",
            f"![coupled {c}]({figs[f'coupled_{c}']})", ""]
    if joint:
        lines += [
            "## 3. Joint identification",
            "",
            f"The {joint.get('coupling')} coupling's joint identified from the virtually measured "
            f"assembly and subsystems (method `{joint.get('method')}`).",
            "",
            _table(joint["pairs"], [
                ("a", "a", ""), ("b", "b", ""), ("k", "k", ".5g"), ("k_true", "k true", ".5g"),
                ("k_std", "k std", ".2g"), ("k_error_pct", "k error %", ".2f"),
                ("c", "c", ".4g"), ("c_true", "c true", ".4g"), ("c_std", "c std", ".2g"),
                ("c_error_pct", "c error %", ".1f")]),
            "",
        ]
        geo = joint.get("geometric_uncertainty")
        if geo:
            lines += [
                "The error bars include the bench's stated geometric uncertainty: the same raw "
                f"channel/impact data re-reduced with {geo['draws']} believed geometries drawn "
                "with the stated position and orientation stds "
                f"({', '.join(s.replace('_', ' ') for s in geo['sources'] if s != 'sensor_mounts')}"
                f"), the joint identified again on each (method `{geo['method']}`)"
                + ("; and again with the nominal geometry and the sensor mounts' resonances drawn "
                   "from their stated scatter (`k std = sqrt(noise² + geometry² + mounts²)`"
                   if "sensor_mounts" in geo["sources"] else "; (`k std = sqrt(noise² + geometry²)`")
                + "; JCGM 101 Monte Carlo, GUM 5.1.2). Each test (A, B, the assembly) gets its "
                "own believed geometry in each draw, as on the bench. `dof`: the total's "
                "Welch-Satterthwaite effective degrees of freedom (a drawn part has draws - 1; "
                "GUM G.4.1); `U95`: its 95 % expanded uncertainty t(0.975, dof) x total std "
                "(GUM G.4.2), the interval to quote when the draws are few.",
                "",
                _table(joint["pairs"], [
                    ("a", "a", ""), ("k_std_noise", "k std, noise", ".3g"),
                    ("k_std_geometry", "k std, geometry", ".3g"),
                    ("k_std_mounts", "k std, sensor mounts", ".3g"), ("k_std", "k std, total", ".3g"),
                    ("k_z", "error / total std", ".2f"), ("k_dof", "k dof", ".3g"),
                    ("k_U95", "k U95", ".3g"),
                    ("c_std_noise", "c std, noise", ".2g"),
                    ("c_std_geometry", "c std, geometry", ".2g"),
                    ("c_std_mounts", "c std, sensor mounts", ".2g"), ("c_std", "c std, total", ".2g"),
                    ("c_dof", "c dof", ".3g"), ("c_U95", "c U95", ".2g")]),
                "",
            ]
            lines += _joint_verdicts(joint)
        if "joint" in figs:
            lines += [f"![joint]({figs['joint']})", ""]
    lines += [
        "## Files",
        "",
        "Every dataset is an `fbslab.frf` HDF5 file in this folder: `*_measured.h5` (virtual "
        "measurements), `*_fitted.h5` (regenerated from the modal models), `truth_*.h5` and "
        "`coupled_*.h5` (full model and prediction per coupling). Headline figures: "
        "`summary.json`.",
        "",
    ]
    report = outdir / "report.md"
    path_for(report).write_text("\n".join(lines), "utf-8")
    return report


def _joint_verdicts(joint: Mapping[str, Any]) -> list[str]:
    """The joint's verdicts judged against noise and geometry (fbslab.joint.geometric_verdicts):
    one row per pair, the noise-only verdict beside it."""
    rows = []
    for p in joint.get("pairs", []):
        g = (p.get("diagnostics") or {}).get("geometry")
        if not g:
            continue
        z, pv, sh = g.get("inertance_z"), g.get("inertance_p"), g.get("k_shift_in_std")
        rows.append(
            f"| {p['a']}={p['b']} | {'yes' if p['identifiable'] else '**no**'} | "
            f"{'yes' if g['noise_only']['identifiable'] else 'no'} | "
            f"{'–' if z is None else f'{z:+.2f}'} | {'–' if pv is None else f'{pv:.2g}'} | "
            f"{'–' if sh is None else f'{sh:.2f}'} | {p.get('reason') or ''} |")
    if not rows:
        return []
    return [
        "Verdicts judged against noise **and** the stated geometry: the score test's one-step "
        "joint inertance over its total std (noise and the draws' spread; Student's t with the "
        "Welch-Satterthwaite dof), a significant inertance a reason only when the k shift it "
        "explains exceeds one total std of k (`fbslab.joint.geometric_verdicts`).",
        "",
        "| pair | identifiable | noise only | inertance z | p | k shift / std | reason |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]
