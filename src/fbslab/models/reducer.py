"""The two-stage spur-gear reducer of Bouslema et al. (C. R. Mecanique 350, 2022), section 3.

Each subsystem is one spur-gear stage with 8 lumped DOFs (the paper's eqs. 21-24):

* subsystem A (stage 1): pinion centre ``x1, y1``, wheel centre ``x2, y2``, motor ``theta11``,
  pinion ``theta12``, wheel ``theta21`` and the A half of the coupling ``theta22``;
* subsystem B (stage 2): the B half of the coupling ``theta31``, pinion ``theta32`` with centre
  ``x3, y3``, wheel ``theta41`` with centre ``x4, y4`` and the receiver ``theta42``.

Labels are ``"A.x1"``, ..., ``"B.theta42"``. Angles follow the paper's convention: both gears
of a mesh have their rotation measured so that a positive rotation of either closes the mesh.

Elements
--------
* bearings: springs ``k_x``, ``k_y`` (dampers ``c_x``, ``c_y``) from each gear centre to ground;
* shafts: massless torsion springs ``k_theta`` (``c_theta``) motor-pinion and wheel-coupling
  (stage A), coupling-pinion and wheel-receiver (stage B);
* mesh: constant mean mesh stiffness along the line of action, ``K_m = k_m v v^T`` (and
  ``C_m = c_m v v^T``), with ``v`` the projection of the DOFs on the line of action. The mesh
  deflection is ``delta = (x_p - x_w) sin(a) + (y_p - y_w) cos(a) + r_bp theta_p + r_bw theta_w``,
  so over ``(x_p, y_p, x_w, y_w, theta_p, theta_w)``::

      v = [sin a, cos a, -sin a, -cos a, r_bp, r_bw]

  This is the derivation behind the paper's eqs. 25-28 (``s3 = sin^2 a``, ``s5 = sin a cos a``,
  ``s7 = r_b12 sin a``, ...; the printed matrices carry typesetting errors, and eq. 29 prints
  ``s3 = sin a`` where ``v v^T`` gives ``sin^2 a``). ``K_m`` has rank one.

Couplings (the paper's section 3, after Kramer 1993 and Nelson & Crandall 1992)
-------------------------------------------------------------------------------
* ``"rigid"``: Kramer's first model, a rigid disc of inertia ``I_c`` split in two halves
  ``I_c/2`` carried by ``A.theta22`` and ``B.theta31``; the interface is ``theta22 = theta31``;
* ``"kramer"``: Kramer's second model, the two halves joined by a torsional spring-damper
  ``k_theta_c``, ``c_theta_c``;
* ``"nelson-crandall"``: translational and torsional spring-dampers ``k_xc, k_yc, k_theta_c``
  between ``(x2, y2, theta22)`` of A and ``(x3, y3, theta31)`` of B (the paper's second RC method).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .._validate import check_number
from ..errors import ConfigError
from .assembly import Joint, JointCase, assemble, two_node
from .lumped import LumpedModel

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib  # type: ignore[no-redef]

__all__ = [
    "COUPLINGS",
    "ORDERINGS",
    "load_parameters",
    "derived_parameters",
    "mesh_vector",
    "stage",
    "subsystems",
    "interface",
    "assembled_model",
    "full_model",
    "joint_case",
    "labels",
]

COUPLINGS = ("rigid", "kramer", "nelson-crandall")
#: DOF orderings of the paper: eq. 21 (coupling DOF theta22 alone last) and eq. 22 (x2, y2,
#: theta22 last, for the second receptance-coupling method).
ORDERINGS = ("first", "second")

_STAGE_ROLES = {
    # role -> (A label, B label)
    "xp": ("x1", "x3"), "yp": ("y1", "y3"),
    "xw": ("x2", "x4"), "yw": ("y2", "y4"),
    "theta_in": ("theta11", None),    # motor (A)
    "theta_p": ("theta12", "theta32"),  # pinion
    "theta_w": ("theta21", "theta41"),  # wheel
    "theta_out": ("theta22", "theta42"),  # coupling half (A) / receiver (B)
    "theta_c": (None, "theta31"),       # coupling half (B)
}


def labels(side: str, ordering: str = "first") -> list[str]:
    """DOF labels of subsystem ``side`` ("A" or "B") in the paper's ordering.

    ``"first"`` (eq. 21): x1 y1 x2 y2 theta11 theta12 theta21 | theta22 for A;
    ``"second"`` (eq. 22): x1 y1 theta11 theta12 theta21 | x2 y2 theta22 for A.
    For B the interface DOFs (x3, y3, theta31) take the place of (x2, y2, theta22).
    """
    if ordering not in ORDERINGS:
        raise ConfigError(f"ordering: unknown {ordering!r} (one of {', '.join(ORDERINGS)})")
    if side == "A":
        first = ["x1", "y1", "x2", "y2", "theta11", "theta12", "theta21", "theta22"]
        second = ["x1", "y1", "theta11", "theta12", "theta21", "x2", "y2", "theta22"]
    elif side == "B":
        first = ["x4", "y4", "x3", "y3", "theta42", "theta41", "theta32", "theta31"]
        second = ["x4", "y4", "theta42", "theta41", "theta32", "x3", "y3", "theta31"]
    else:
        raise ConfigError(f"side: unknown subsystem {side!r} (A or B)")
    return [f"{side}.{x}" for x in (first if ordering == "first" else second)]


# ---------------------------------------------------------------------------- parameters
def _deep_merge(base: Mapping, extra: Mapping) -> dict:
    """A deep copy of ``base`` with ``extra`` merged in, nested mappings merged recursively."""
    out = copy.deepcopy(dict(base))
    for key, val in extra.items():
        if isinstance(val, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _deep_merge(out[key], val)
        else:
            out[key] = copy.deepcopy(val)
    return out


def load_parameters(path: str | Path | None = None,
                    overrides: Mapping[str, Any] | None = None) -> dict:
    """The reducer's parameters: the embedded default ``data/reducer.toml``, or a TOML file,
    deep-merged with ``overrides``.

    Optional tables ``[subsystem.A]`` and ``[subsystem.B]`` override ``stiffness``, ``damping``
    and ``inertia`` keys for one stage only (used by the shaft and bearing studies).
    """
    if path is None:
        text = resources.files("fbslab").joinpath("data/reducer.toml").read_text("utf-8")
        source = "embedded default data/reducer.toml"
    else:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"{p}: no such parameter file")
        text = p.read_text("utf-8")
        source = str(p)
    try:
        params = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: invalid TOML ({exc})") from None
    if overrides:
        params = _deep_merge(params, overrides)
    derived_parameters(params)  # validates
    return params


def _positive(value: Any, name: str) -> float:
    return check_number(value, f"parameter {name}", low=0.0, strict=True, error=ConfigError)


def _nonneg(value: Any, name: str) -> float:
    return check_number(value, f"parameter {name}", low=0.0, error=ConfigError)


def derived_parameters(params: Mapping[str, Any], side: str = "A") -> dict[str, float]:
    """Numbers the stage model uses, derived from ``params`` for subsystem ``side``.

    Returns radii (m), base radii (m), masses (kg), inertias (kg m^2), stiffnesses and damping
    coefficients in SI units. Raises :class:`ConfigError` naming a missing or invalid value.
    """
    try:
        g, s, d, i, m = (params[t] for t in ("gear", "stiffness", "damping", "inertia", "mass"))
    except KeyError as exc:
        raise ConfigError(f"parameters: missing table [{exc.args[0]}]") from None
    side_over = params.get("subsystem", {}).get(side, {})
    s = {**s, **side_over.get("stiffness", {})}
    d = {**d, **side_over.get("damping", {})}
    i = {**i, **side_over.get("inertia", {})}
    m = {**m, **side_over.get("mass", {})}
    try:
        module = _positive(g["module"], "gear.module")
        zp = _positive(g["teeth_pinion"], "gear.teeth_pinion")
        zw = _positive(g["teeth_wheel"], "gear.teeth_wheel")
        alpha = math.radians(_positive(g["pressure_angle_deg"], "gear.pressure_angle_deg"))
        k_b = _positive(s["bearing"], "stiffness.bearing")
        k_t = _positive(s["shaft_torsion"], "stiffness.shaft_torsion")
        k_m = _positive(s["mesh"], "stiffness.mesh")
        beta = _nonneg(d.get("beta", 0.0), "damping.beta")
        i_in = _positive(i["motor"] if side == "A" else i["receiver"],
                         "inertia.motor" if side == "A" else "inertia.receiver")
        i_c = _positive(i["coupling"], "inertia.coupling")
        m_p = _positive(m["pinion"], "mass.pinion")
        m_w = _positive(m["wheel"], "mass.wheel")
    except KeyError as exc:
        raise ConfigError(f"parameters: missing value {exc.args[0]!r}") from None
    r_p, r_w = module * zp / 2, module * zw / 2
    # Polar inertias: given, or those of solid discs of the pitch radius, m r^2 / 2.
    I_p = _positive(i.get("pinion", m_p * r_p**2 / 2), "inertia.pinion")
    I_w = _positive(i.get("wheel", m_w * r_w**2 / 2), "inertia.wheel")
    return {
        "alpha": alpha,
        "r_p": r_p, "r_w": r_w,
        "rb_p": r_p * math.cos(alpha), "rb_w": r_w * math.cos(alpha),
        "m_p": m_p, "m_w": m_w,
        "I_p": I_p, "I_w": I_w,
        "I_end": i_in, "I_c": i_c,
        "k_bearing": k_b, "k_shaft": k_t, "k_mesh": k_m,
        "c_bearing": _nonneg(d.get("bearing", beta * k_b), "damping.bearing"),
        "c_shaft": _nonneg(d.get("shaft_torsion", beta * k_t), "damping.shaft_torsion"),
        "c_mesh": _nonneg(d.get("mesh", beta * k_m), "damping.mesh"),
    }


def mesh_vector(alpha: float, rb_pinion: float, rb_wheel: float) -> np.ndarray:
    """Projection ``v`` of ``(x_p, y_p, x_w, y_w, theta_p, theta_w)`` on the line of action.

    The mesh deflection is ``delta = v . q``; the mesh stiffness matrix is ``k_m v v^T``.
    """
    s, c = math.sin(alpha), math.cos(alpha)
    return np.array([s, c, -s, -c, rb_pinion, rb_wheel])


def _stage_parts(params: Mapping[str, Any], side: str):
    """Masses per DOF and element list (dofs, K_e, C_e) of one stage, labelled."""
    p = derived_parameters(params, side)
    col = 0 if side == "A" else 1
    L = {role: (f"{side}.{names[col]}" if names[col] else None)
         for role, names in _STAGE_ROLES.items()}
    masses = {
        L["xp"]: p["m_p"], L["yp"]: p["m_p"], L["xw"]: p["m_w"], L["yw"]: p["m_w"],
        L["theta_p"]: p["I_p"], L["theta_w"]: p["I_w"],
    }
    if side == "A":
        masses[L["theta_in"]] = p["I_end"]
        masses[L["theta_out"]] = p["I_c"] / 2
        shafts = [(L["theta_in"], L["theta_p"]), (L["theta_w"], L["theta_out"])]
    else:
        masses[L["theta_c"]] = p["I_c"] / 2
        masses[L["theta_out"]] = p["I_end"]
        shafts = [(L["theta_c"], L["theta_p"]), (L["theta_w"], L["theta_out"])]
    elements = []
    for dof in (L["xp"], L["yp"], L["xw"], L["yw"]):
        elements.append(([dof], np.array([[p["k_bearing"]]]), np.array([[p["c_bearing"]]])))
    for a, b in shafts:
        elements.append(([a, b], two_node(p["k_shaft"]), two_node(p["c_shaft"])))
    v = mesh_vector(p["alpha"], p["rb_p"], p["rb_w"])
    vv = np.outer(v, v)
    mesh_dofs = [L["xp"], L["yp"], L["xw"], L["yw"], L["theta_p"], L["theta_w"]]
    elements.append((mesh_dofs, p["k_mesh"] * vv, p["c_mesh"] * vv))
    return masses, elements, p


def _build(name: str, dof_labels: list[str], masses: Mapping[str, float], elements,
           info: Mapping[str, Any] | None = None) -> LumpedModel:
    idx = {lab: k for k, lab in enumerate(dof_labels)}
    n = len(dof_labels)
    M, K, C = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    for lab, m in masses.items():
        M[idx[lab], idx[lab]] += m
    for dofs, Ke, Ce in elements:
        ii = [idx[d] for d in dofs]
        K[np.ix_(ii, ii)] += Ke
        C[np.ix_(ii, ii)] += Ce
    return LumpedModel(dof_labels, M, K, C, name=name, info=info)


def stage(params: Mapping[str, Any] | None = None, side: str = "A",
          ordering: str = "first") -> LumpedModel:
    """One spur-gear stage (subsystem A or B), 8 DOFs, with half the coupling inertia."""
    params = load_parameters() if params is None else params
    dof_labels = labels(side, ordering)
    masses, elements, p = _stage_parts(params, side)
    return _build(f"subsystem {side}", dof_labels, masses, elements, info={"derived": p})


def subsystems(params: Mapping[str, Any] | None = None,
               coupling: str = "rigid", ordering: str = "first") -> tuple[LumpedModel, LumpedModel]:
    """Subsystems A and B as the paper splits the reducer (each with ``I_c/2``).

    The subsystems do not depend on the coupling model (the coupling's inertia is always split
    between them); ``coupling`` is only validated, for symmetry with :func:`interface`.

    Examples
    --------
    >>> A, B = subsystems()
    >>> len(A.labels), len(B.labels)
    (8, 8)
    >>> A.labels[-1], B.labels[-1]   # the coupling halves, joined by :func:`interface`
    ('A.theta22', 'B.theta31')
    """
    _check_coupling(coupling)
    params = load_parameters() if params is None else params
    return stage(params, "A", ordering), stage(params, "B", ordering)


def _check_coupling(coupling: str) -> None:
    if coupling not in COUPLINGS:
        raise ConfigError(f"coupling: unknown model {coupling!r} (one of {', '.join(COUPLINGS)})")


def interface(params: Mapping[str, Any] | None = None,
              coupling: str = "rigid") -> tuple[list[tuple[str, str]], list[Joint]]:
    """Interface between A and B for a coupling model: rigid pairs and joints.

    Returns
    -------
    rigid : list of (a, b)
        ``[("A.theta22", "B.theta31")]`` for ``"rigid"``, empty otherwise.
    joints : list of Joint
        Kramer: the torsional joint; Nelson-Crandall: x, y and torsional joints.
    """
    _check_coupling(coupling)
    params = load_parameters() if params is None else params
    if coupling == "rigid":
        return [("A.theta22", "B.theta31")], []
    cp = params.get("coupling", {})
    if coupling == "kramer":
        kc = cp.get("kramer", {})
        return [], [Joint("A.theta22", "B.theta31",
                          k=_positive(kc.get("k_theta"), "coupling.kramer.k_theta"),
                          c=_nonneg(kc.get("c_theta", 0.0), "coupling.kramer.c_theta"))]
    nc = cp.get("nelson_crandall", {})
    return [], [
        Joint("A.x2", "B.x3", k=_positive(nc.get("k_x"), "coupling.nelson_crandall.k_x"),
              c=_nonneg(nc.get("c_x", 0.0), "coupling.nelson_crandall.c_x")),
        Joint("A.y2", "B.y3", k=_positive(nc.get("k_y"), "coupling.nelson_crandall.k_y"),
              c=_nonneg(nc.get("c_y", 0.0), "coupling.nelson_crandall.c_y")),
        Joint("A.theta22", "B.theta31",
              k=_positive(nc.get("k_theta"), "coupling.nelson_crandall.k_theta"),
              c=_nonneg(nc.get("c_theta", 0.0), "coupling.nelson_crandall.c_theta")),
    ]


def assembled_model(params: Mapping[str, Any] | None = None,
                    coupling: str = "rigid") -> LumpedModel:
    """The reducer assembled from subsystems A, B and the coupling (primal assembly)."""
    params = load_parameters() if params is None else params
    A, B = subsystems(params, coupling)
    rigid, joints = interface(params, coupling)
    return assemble([A, B], rigid=rigid, joints=joints, name=f"reducer AB ({coupling})")


def joint_case(params: Mapping[str, Any] | None = None, coupling: str = "kramer") -> JointCase:
    """The reducer as a joint-identification case: subsystems A and B, the full model (ground
    truth of the coupled FRFs) and the coupling's joints (the parameters to identify).

    ``coupling`` is ``"kramer"`` or ``"nelson-crandall"`` (the rigid coupling has no joint).
    """
    _check_coupling(coupling)
    if coupling == "rigid":
        raise ConfigError("coupling: the rigid coupling has no joint to identify "
                          "(kramer or nelson-crandall)")
    params = load_parameters() if params is None else params
    A, B = subsystems(params, coupling)
    return JointCase(A, B, full_model(params, coupling), interface(params, coupling)[1])


def full_model(params: Mapping[str, Any] | None = None, coupling: str = "rigid") -> LumpedModel:
    """Ground truth: the two-stage reducer built directly as one system (not by assembly).

    With the rigid coupling the two coupling halves are one DOF ``A.theta22`` of inertia ``I_c``
    (``B.theta31`` is an alias of it): 15 DOFs. With the elastic couplings: 16 DOFs.

    Examples
    --------
    >>> len(full_model(coupling="rigid").labels), len(full_model(coupling="kramer").labels)
    (15, 16)
    """
    _check_coupling(coupling)
    params = load_parameters() if params is None else params
    mA, eA, pA = _stage_parts(params, "A")
    mB, eB, pB = _stage_parts(params, "B")
    dof_labels = labels("A") + labels("B")
    masses = {**mA, **mB}
    elements = eA + eB
    aliases = {}
    if coupling == "rigid":
        # One rigid disc: merge B.theta31 into A.theta22 (its mass and its elements).
        masses["A.theta22"] = masses["A.theta22"] + masses.pop("B.theta31")
        dof_labels.remove("B.theta31")
        elements = [([("A.theta22" if d == "B.theta31" else d) for d in dofs], Ke, Ce)
                    for dofs, Ke, Ce in elements]
        aliases = {"B.theta31": "A.theta22"}
    else:
        for j in interface(params, coupling)[1]:
            elements.append(([j.a, j.b], two_node(j.k), two_node(j.c)))
    model = _build(f"reducer full ({coupling})", dof_labels, masses, elements,
                   info={"coupling": coupling, "derived_A": pA, "derived_B": pB})
    if aliases:
        model = LumpedModel(model.labels, model.M, model.K, model.C, name=model.name,
                            aliases=aliases, info=model.info)
    return model
