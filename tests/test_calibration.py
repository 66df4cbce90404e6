"""Choosing Phi_bg from a run's Fig. 4.1 data (`clustertrace.calibration`).

Known answers: two synthetic populations of pairs (distributed sinks with
steady potentials at -1e9..-5e9 cm^2 s^-2, clustered ones scattering at
-1.3e10..-1e11), one population with no break, and the pipeline's own Fig.
4.1 table of a synthetic series.
"""
import os

import numpy as np
import pandas as pd
import pytest

from clustertrace.calibration import THESIS_PHI_BG, calibrate_phi_bg, phi_bg_from_depth
from conftest import SHARED_DATA


def _pairs(n_shallow=300, n_deep=300, s_shallow=0.02, s_deep=0.3, seed=0,
           lo=(9.0, 9.7), hi=(10.1, 11.0)):
    rng = np.random.default_rng(seed)
    phi = -10 ** np.concatenate([rng.uniform(*lo, n_shallow), rng.uniform(*hi, n_deep)])
    ratio = np.exp(np.concatenate([rng.normal(0, s_shallow, n_shallow),
                                   rng.normal(0, s_deep, n_deep)]))
    return pd.DataFrame({"phi_mean_cgs": phi, "ratio": ratio})


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_break_between_the_populations_with_its_range(seed):
    cal = calibrate_phi_bg(_pairs(seed=seed))
    assert cal.method == "change-point" and cal.warning is None
    assert -10 ** 10.1 <= cal.phi_bg_low <= cal.phi_bg <= cal.phi_bg_high <= -10 ** 9.7
    assert cal.break_fraction == 1.0 and cal.delta_bic > 100
    assert cal.scatter_deep / cal.scatter_shallow == pytest.approx(15, rel=0.3)
    assert cal.thesis_phi_bg == THESIS_PHI_BG == -1e11
    assert "thesis -1e+11" in cal.describe()
    # seeded: the same input gives the same answer
    assert calibrate_phi_bg(_pairs(seed=seed)) == cal


def test_overlapping_populations_give_the_onset_of_the_scatter():
    """When the populations overlap in potential (steady sinks down to
    10^10.3, scattered ones from 10^9.9), the break is where the scattered
    population starts: the shallowest potential with virialised motions, the
    thesis's reading of its Fig. 4.1."""
    cal = calibrate_phi_bg(_pairs(lo=(9.0, 10.3), hi=(9.9, 11.0), seed=4))
    assert cal.method == "change-point"
    assert -10 ** 10.0 <= cal.phi_bg <= -10 ** 9.8


def test_no_break_is_said_not_guessed():
    rng = np.random.default_rng(5)
    flat = pd.DataFrame({"phi_mean_cgs": -10 ** rng.uniform(9, 11, 600),
                         "ratio": np.exp(rng.normal(0, 0.1, 600))})
    cal = calibrate_phi_bg(flat)
    assert cal.method == "no-break" and cal.phi_bg is None and cal.warning
    # scatter *falling* with depth is not the thesis's signature either
    rev = _pairs(s_shallow=0.3, s_deep=0.02)
    assert calibrate_phi_bg(rev).method == "no-break"
    few = calibrate_phi_bg(_pairs(n_shallow=5, n_deep=5))
    assert few.method == "no-break" and "only 10 pairs" in few.warning


def test_depth_fallback():
    pos = np.array([[0.0, 0, 0], [0.5, 0, 0], [5.0, 0, 0], [5.3, 0, 0]])
    value, deep = phi_bg_from_depth(pos, np.full(4, 100.0))
    assert deep < 0 and value == pytest.approx(0.1 * deep)
    assert phi_bg_from_depth(pos[:1], [1.0]) == (None, None)


PHANTOM = os.path.join(SHARED_DATA, "phantom-cluster")


@pytest.mark.skipif(not os.path.isdir(PHANTOM),
                    reason="the shared Phantom run (../shared/data/phantom-cluster) is absent")
def test_phantom_run_from_the_api_shows_no_break():
    """Phantom dumps carry no sink ids: `potential_change_data` reconstructs
    them as the pipeline does and gives the pipeline's 627 pairs (measured
    through `clustertrace trace`); the run shows no rise of the scatter
    towards deeper potentials, and the calibration says so."""
    from clustertrace import open_series
    from clustertrace.potentials import potential_change_data
    data = potential_change_data(open_series(PHANTOM))
    assert len(data) == 627
    assert set(data["sink"]) <= set(range(1, 50))
    cal = calibrate_phi_bg(data)
    assert cal.method == "no-break" and cal.phi_bg is None
    assert "1.5 times" in cal.warning
