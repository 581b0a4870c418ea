"""Universal files written by pyuff itself (not by fbslab), for the io and CLI tests."""

from __future__ import annotations

import numpy as np

from fbslab.io import parse_dof

#: pyuff's ordinate specific data types: displacement, velocity, acceleration (over force 13)
SPEC = {"receptance": 8, "mobility": 11, "accelerance": 12}


def pyuff_records(freq, H, outputs, inputs, quantity, *, binary=False, func_type=4,
                  even=True, order=None):
    """pyuff dataset-58 dicts of every (output, input) pair of H (n_freq, n_out, n_in)."""
    import pyuff

    pairs = [(o, i) for o in range(len(outputs)) for i in range(len(inputs))]
    if order is not None:
        pairs = [pairs[k] for k in order]
    sets = []
    for o, i in pairs:
        rn, rd = parse_dof(outputs[o])
        fn, fd = parse_dof(inputs[i])
        sets.append(pyuff.prepare_58(
            binary=int(binary), func_type=func_type, rsp_node=rn, rsp_dir=rd, ref_node=fn,
            ref_dir=fd, data=np.array(H[:, o, i]), x=np.array(freq), id1="pyuff test",
            rsp_ent_name="beam", ref_ent_name="beam", abscissa_spacing=int(even),
            abscissa_spec_data_type=18, ordinate_spec_data_type=SPEC[quantity],
            orddenom_spec_data_type=13))
    return sets


def write_pyuff(path, sets):
    """Write pyuff dicts to a new file with pyuff ('add' to a missing file: pyuff's
    'overwrite' mode loses a binary first record)."""
    import pyuff

    path.unlink(missing_ok=True)
    pyuff.UFF(str(path)).write_sets(sets, mode="add")
    return path


def known_frf(n_out=2, n_in=2, seed=0, n_freq=40):
    """Known FRF values on a grid that ASCII universal files print exactly (10 + 0.5 k Hz)."""
    rng = np.random.default_rng(seed)
    freq = 10.0 + 0.5 * np.arange(n_freq)
    H = (rng.standard_normal((n_freq, n_out, n_in))
         + 1j * rng.standard_normal((n_freq, n_out, n_in))) * 10.0 ** rng.uniform(-9, -3)
    return freq, H
