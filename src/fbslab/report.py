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

__all__ = ["TARGETS", "write_report"]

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
            curves = [Curve.from_frf(meas, o, i, f"measured ({noise_text})", **meas_style)]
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

        fig = joint_figure(result.joint.estimate, result.joint.truth,
                           title="Identified joint against the truth")
        save(fig, "joint")
    return paths


def _pct(rows: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> list[dict[str, Any]]:
    """Copies of ``rows`` with the fractions under ``keys`` in percent."""
    return [{**r, **{k: 100 * r[k] for k in keys if r.get(k) is not None}} for r in rows]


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
    vp = summary.get("measurement", {}).get("virtual_point")
    if vp:
        lines += [
            "",
            "## Virtual point: the hub DOFs from sensors and impacts",
            "",
            "The hub DOFs (A.x2, A.y2, A.theta22 / B.x3, B.y3, B.theta31) are not measured as "
            "such: they are reconstructed by the virtual point transformation (de Klerk, Rixen, "
            "Voormeeren 2008; van der Seijs et al. 2013) from the hub's sensor channels and "
            f"impacts, with the bench errors {', '.join(result.setup.vpt.errors.active()) or 'none'}"
            " (fbslab/data/vpt.toml, `[vpt]`). A hub is consistent when the band indicator chi "
            "(residual power of the channels the rigid interface modes cannot explain, over the "
            "noise it should have) stays below its threshold; an inconsistent hub means that "
            "the reconstruction carries errors beyond the noise (geometry, local flexibility), "
            "which the fit and the joint error bars do not include.",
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
        lines += ["", f"![layout]({figs['vpt_layout']})", "",
                  f"![consistency]({figs['vpt_consistency']})",
                  "", "The error budget per bench error (each alone, then all together) is "
                  "printed by `python benchmarks/vpt_budget.py` (README, virtual point)."]
    lines += [
        "",
        "## 1. Subsystems: virtual measurement and modal fit",
        "",
        "Each subsystem is measured at all 8 DOFs for the excitations "
        f"A: {', '.join(cfg['measurement']['A_inputs'])}; "
        f"B: {', '.join(cfg['measurement']['B_inputs'])} (rotational DOFs measured "
        f"{cfg['measurement'].get('rotations', 'direct')}); "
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
