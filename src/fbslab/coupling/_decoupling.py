"""Dual decoupling (Voormeeren & Rixen 2012): removing a known subsystem from an assembly."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from .._util import label_tuple as _labels
from ..errors import LabelError, ValidationError
from ..frf import FRF
from ._operators import Ref, _Sub
from ._parsing import _as_label_list, _check_frfs, _need, _parse_interfaces
from ._solver import _engine, _parse_regularization, _wrap
from ._types import COND_THRESHOLD, CouplingInfo, Interface


def decouple(
    assembly: FRF,
    subsystem: FRF,
    interfaces: Sequence[Interface],
    outputs: Sequence[str] | str | None = None,
    inputs: Sequence[str] | str | None = None,
    *,
    extended: Sequence[str] | bool | None = None,
    regularization: Mapping[str, Any] | None = None,
    return_info: bool = False,
    names: Sequence[str] | None = None,
    cond_threshold: float = COND_THRESHOLD,
) -> FRF | tuple[FRF, CouplingInfo]:
    """Remove a known subsystem from an assembly (dual decoupling, Voormeeren & Rixen 2012).

    LM-FBS of ``blockdiag(Y_AB, -Y_R)``: the removed subsystem ``R`` enters with a minus sign.
    Imposed conditions (module docstring, eq. 3):

    * **compatibility** ``u_AB(x) = u_R(x)`` on the interface DOFs of ``R`` (the labels of
      ``interfaces`` that belong to ``subsystem``) and on the ``extended`` internal DOFs;
    * **equilibrium**: the decoupling forces act on the interface DOFs only.

    With ``extended`` the compatibility is over-determined and solved in the least-squares
    sense (exact for consistent data, a filter for noisy data). Joint parameters in
    ``interfaces`` are irrelevant: only the labels are used, because the remaining system at
    its own DOFs does not depend on a massless joint's free end.

    Parameters
    ----------
    assembly : FRF
        FRFs of the assembly; must hold every compatibility DOF as output and input.
    subsystem : FRF
        The subsystem to remove, same lines and quantity, holding those DOFs too.
    interfaces : sequence
        The interface description used for coupling (pairs, Joint, JointMatrix); pairs that do
        not touch ``subsystem`` are ignored.
    outputs, inputs : sequence of str, optional
        Default: the assembly's outputs (inputs) that are not DOFs of ``subsystem``.
    extended : sequence of str or True, optional
        Internal DOFs of ``subsystem`` added to the compatibility set (True: all its DOFs
        that both FRFs hold as outputs and inputs).
    regularization, return_info, names, cond_threshold
        As in :func:`couple`.

    Returns
    -------
    FRF (and CouplingInfo)
    """
    snames = list(names) if names is not None else ["assembly", "removed subsystem"]
    if len(snames) != 2:
        raise ValidationError("names: decouple takes two names (assembly, subsystem)")
    _check_frfs([assembly, subsystem], snames)
    freq = assembly.freq
    subs = [
        _Sub(snames[0], assembly, 1.0, {x: k for k, x in enumerate(assembly.outputs)},
             {x: k for k, x in enumerate(assembly.inputs)}),
        _Sub(snames[1], subsystem, -1.0, {x: k for k, x in enumerate(subsystem.outputs)},
             {x: k for k, x in enumerate(subsystem.inputs)}),
    ]
    removed = subs[1].labels
    rows, _ = _parse_interfaces(interfaces)
    iface: list[str] = []
    for r in rows:
        for lab in (r.a, r.b):
            if lab is not None and lab in removed and lab not in iface:
                iface.append(lab)
    if not iface:
        raise ValidationError(f"interfaces: no interface DOF belongs to {snames[1]}; nothing "
                              "to decouple")
    ext: list[str] = []
    if extended is True:
        ext = [x for x in subsystem.outputs if x in subs[1].cols and x in subs[0].rows
               and x in subs[0].cols and x not in iface]
    elif extended:
        for x in _labels(list(extended), "extended"):
            if x not in removed:
                raise LabelError(f"extended: {x!r} is not a DOF of {snames[1]}")
            if x not in iface:
                ext.append(x)
    for lab in iface + ext:
        _need(subs[0], lab, "decoupling")
        _need(subs[1], lab, "decoupling")
    compat = [((0, x), (1, x)) for x in iface + ext]
    equil = [((0, x), (1, x)) for x in iface]

    def refs(labels: list[str] | None, axis: str) -> list[Ref]:
        table = subs[0].rows if axis == "rows" else subs[0].cols
        what = "output" if axis == "rows" else "input"
        every = assembly.outputs if axis == "rows" else assembly.inputs
        if labels is None:
            return [(0, x) for x in every if x not in removed]
        out = []
        for x in labels:
            if x in removed:
                raise LabelError(f"{what}s: {x!r} belongs to the removed subsystem {snames[1]}")
            if x not in table:
                raise LabelError(f"{what}s: {snames[0]} has no {what} {x!r}")
            out.append((0, x))
        return out

    out_refs = refs(_as_label_list(outputs, "outputs"), "rows")
    in_refs = refs(_as_label_list(inputs, "inputs"), "cols")
    if not out_refs or not in_refs:
        raise ValidationError(f"decoupling: {snames[0]} has no DOF left outside {snames[1]}")
    reg = _parse_regularization(regularization)
    H, cond, rinfo, truncated = _engine(subs, freq, out_refs, in_refs, compat, equil, [], reg,
                                        cond_threshold, return_info, "decoupling")
    prov: dict[str, Any] = {
        "source": "decoupling",
        "method": "LM-FBS dual decoupling",
        "assembly": snames[0],
        "removed": snames[1],
        "compatibility": iface + ext,
        "equilibrium": iface,
    }
    if reg is not None:
        prov["regularization"] = reg
    frf = _wrap(freq, H, [x for _, x in out_refs], [x for _, x in in_refs], assembly.quantity,
                prov)
    if not return_info:
        return frf
    texts = tuple(f"{x} (compatibility + equilibrium)" for x in iface) + tuple(
        f"{x} (compatibility)" for x in ext)
    return frf, CouplingInfo(freq, cond, texts, rinfo, truncated)  # type: ignore[arg-type]
