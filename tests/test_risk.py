"""The one definition of risk (submission/risk.py), on hand-computed arrays."""

import math

import numpy as np
import pytest

from submission import risk


@pytest.mark.parametrize("rho, expected", [([0.2, 0.91, 0.5], 0.91), ([0.2, np.nan], math.inf), ([np.inf], math.inf),
                                           ([], math.inf)])  # fmt: skip
def test_max_rho_of_nan_or_empty_is_infinite(rho, expected):
    assert risk.max_rho(rho) == pytest.approx(expected)


def test_rows_max_rho_is_max_rho_row_by_row():
    rho = np.array([[0.2, 0.9], [0.5, np.nan], [1.2, 0.1]])
    assert risk.rows_max_rho(rho) == pytest.approx([0.9, math.inf, 1.2])
    assert [risk.max_rho(r) for r in rho] == pytest.approx(list(risk.rows_max_rho(rho)))


def test_maintenance_is_the_worst_loss_a_split_counts_high_and_an_unmodelled_loss_is_unknown():
    cont = np.array([[1.2, 0.9], [np.inf, 0.5], [0.4, np.nan]])
    got = risk.maintenance(cont)
    assert got[:2] == pytest.approx([1.2, risk.GAME_OVER_CONTINGENCY]) and np.isnan(got[2])
    assert risk.maintenance(np.zeros((2, 0))) == pytest.approx([0.0, 0.0])


def test_stressed_and_combined():
    assert risk.stressed(True, [0.1]) == risk.GAME_OVER_CONTINGENCY
    assert risk.stressed(False, [0.4, np.nan]) == risk.GAME_OVER_CONTINGENCY
    assert risk.stressed(False, [0.4, 0.7]) == pytest.approx(0.7)
    assert risk.combined(0.8, math.nan) == pytest.approx(0.8)
    assert risk.combined(0.8, 0.9) == pytest.approx(0.9) and risk.combined(0.95, 0.9) == pytest.approx(0.95)


def test_pick_filters_by_the_baseline_before_the_loss_tie_break():
    """Issue 22, bug 1: risks 0.90 and 0.915 (the second with lower losses), baseline 0.91, margin 0.02. The
    lower-loss one loses to the baseline, so the tie-break must not pick it and then give up: 0.90 wins."""
    assert risk.pick([0.90, 0.915], [30.0, 20.0], baseline=0.91, loss_margin=0.02) == 0
    assert risk.pick([0.90, 0.915], [30.0, 20.0], baseline=None, loss_margin=0.02) == 1  # both compete: losses win
    assert risk.pick([0.92, 0.915], [30.0, 20.0], baseline=0.91, loss_margin=0.02) is None


def test_pick_lowest_risk_then_losses_then_first():
    assert risk.pick([0.8, 0.7, 0.7], [1.0, 2.0, 1.0], None, 0.0) == 2
    assert risk.pick([0.8, 0.7, 0.7], [math.nan, math.nan, math.nan], None, 0.0) == 1
    assert risk.pick([0.80, 0.81, 0.9], [30.0, 20.0, 10.0], None, 0.02) == 1
    assert risk.pick([], [], None, 0.0) is None
