"""The generated coefficient module equals what its generator makes of scipy's tables now."""

import importlib.util
from pathlib import Path

import numpy as np

from srfm_cli import integrator as ig

ROOT = Path(__file__).resolve().parents[1]


def test_tableau_module_is_regenerated_identically():
    spec = importlib.util.spec_from_file_location("gen_tableaus", ROOT / "tools" / "gen_tableaus.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    assert (ROOT / "srfm_cli" / "tableau_data.py").read_text() == gen.module_text()


def test_integrator_tables_are_scipys_bit_for_bit():
    from scipy.integrate._ivp import dop853_coefficients as dc
    from scipy.integrate._ivp.rk import RK45

    A5, B5, C5, E5 = ig.TABLEAUS["dopri5"][:4]
    for ours, theirs in ((A5, RK45.A), (B5, RK45.B), (C5, RK45.C), (E5, RK45.E)):
        np.testing.assert_array_equal(ours, np.asarray(theirs, dtype=float))
    t8 = ig.TABLEAUS["dop853"]
    s = dc.N_STAGES
    for ours, theirs in ((t8[0], dc.A[:s, :s]), (t8[1], dc.B), (t8[2], dc.C[:s]), (t8[3], dc.E5), (t8[4], dc.E3),
                         (t8[9], dc.A), (t8[10], dc.C), (t8[11], dc.D)):
        np.testing.assert_array_equal(ours, theirs)
