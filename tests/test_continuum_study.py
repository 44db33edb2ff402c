"""The study against the continuum (campaign/studies/continuum.py): extrapolation and scoring."""

import math

import numpy as np
import pytest

from campaign.studies import continuum


def _outcome(u_end, onset=math.nan, status="converged", start=(1.0, 2.0)):
    """A straight path from ``start`` to ``start + u_end`` over load factors 0..1."""
    factors = np.linspace(0.0, 1.0, 7)
    path = np.asarray(start) + factors[:, None] * np.asarray(u_end)
    return {"status": status, "path": path, "load_factors": factors, "onset": onset, "touched": False,
            "volume_fraction": 0.5, "seconds": 1.0, "cpu_s": 1.0, "newton_iterations": 3}


@pytest.mark.parametrize("order", [1.3, 2.0, 3.0])
def test_richardson_recovers_the_limit_of_a_power_law(order):
    """u(h) = u* + C h^p on h = 1, 1/2, 1/4 extrapolates to u* (and the onset alike)."""
    limit, c, onset_limit = np.array([-0.64, 0.15]), np.array([0.1, -0.02]), 0.12
    rungs = [_outcome(limit + c * h**order, onset_limit + 0.05 * h**order) for h in (1.0, 0.5, 0.25)]
    ext = continuum.richardson(rungs)
    np.testing.assert_allclose(ext.path[-1] - ext.path[0], limit, atol=1e-12)
    assert ext.order == pytest.approx(order, abs=1e-9)
    assert ext.onset == pytest.approx(onset_limit, abs=1e-12)
    # The reference's uncertainty is the finest rung's distance to it.
    assert ext.uncertainty == pytest.approx(np.linalg.norm(c * 0.25**order) / np.linalg.norm(limit))


def test_richardson_clips_the_order_and_refuses_failures():
    limit = np.array([1.0, 0.0])
    # Non-monotone rungs (the finer difference larger) would give an order below 1: clipped.
    rungs = [_outcome(limit + [0.01, 0]), _outcome(limit + [0.03, 0]), _outcome(limit)]
    assert continuum.richardson(rungs).order == continuum.MIN_ORDER
    assert continuum.richardson([_outcome(limit), _outcome(limit, status="not_converged"), _outcome(limit)]) is None


def test_rows_score_port_and_onset_against_the_reference():
    from campaign.search.targets import TargetPath
    from campaign.studies.accuracy import Run, Setting

    from helpers import config_path

    target = TargetPath.from_yaml(config_path("targets", "kink1_mid_45.yaml"))
    reference = Run(Setting("reference", "ref"), [_outcome([-2.0, 2.0], 0.5), _outcome([0.0, 3.0])])
    run = Run(Setting("continuum", "x"), [_outcome([-1.8, 1.8], 0.4), _outcome([0.0, 3.0], status="timeout")])
    row = continuum.continuum_row(run, reference, [target], contact_designs=[0])
    assert row["port_error"][0] == pytest.approx(0.1)
    assert math.isnan(row["port_error"][1]) and row["failures"] == 1
    assert row["onset_error"][0] == pytest.approx(0.1)
    assert row["port_error_max"] == pytest.approx(0.1)


def test_reference_run_reports_which_rung_failed():
    rungs = [continuum.Run(continuum.Setting("ladder", str(k)), [_outcome([1.0, 0.0], status=s)])
             for k, s in enumerate(["converged", "not_converged", "converged"])]
    ref = continuum.reference_run(rungs)
    assert ref.outcomes[0]["status"] == "not_converged"
    assert ref.outcomes[0]["failed_rungs"] == [{"subcell": 2, "status": "not_converged", "load": 1.0}]
