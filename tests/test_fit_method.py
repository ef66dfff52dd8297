"""``pdpas process --method fit``: the whole-drop joint fit as a processing method
(``pdpas_jax/app/_fit.py``), against the best method and the simulator's truth."""

import numpy as np
import pytest

import pdpas_jax as pj
from pdpas_jax.app._campaign import process_campaign
from pdpas_jax.app._pipeline import process_drop


@pytest.fixture(scope="module")
def sim():
    return pj.simulate_drop("cds", "tactical", seed=7, duration="short")


@pytest.fixture(scope="module")
def result(sim):
    return process_drop(sim.drop, ("best", "fit"), progress=None)


def _pre_gps(res, m, q):
    return res.errors[m]["truth"]["phases"]["exit_to_gps"][q]["rms"]


def test_fit_is_within_1p5x_the_best_method_before_gps(result):
    d = result.solutions["fit"].diagnostics
    assert d["converged"], d
    for q in ("pos_horiz_m", "pos_vert_m"):
        fit, best = _pre_gps(result, "fit", q), _pre_gps(result, "best", q)
        assert fit <= 1.5 * best, (q, fit, best)
    # the whole record, not only the outage: the fit follows GPS after acquisition
    ph = result.errors["fit"]["truth"]["phases"]
    assert all(np.isfinite(p["pos_horiz_m"]["rms"]) for p in ph.values() if p["pos_horiz_m"])


def test_fit_recovers_the_lever_arm_and_scale_factors_within_3_sigma(result, sim):
    f = result.solutions["fit"].fitted
    lever = np.asarray(sim.truth["lever_arm_m"])
    err = np.abs(np.asarray(f["gps_lever_arm_m"]["value"]) - lever)
    assert np.all(err < 3.0 * np.asarray(f["gps_lever_arm_m"]["sigma"])), err
    true_scale = np.asarray(sim.truth["sensor"].errors.accel_scale) * 1e6
    err = np.abs(np.asarray(f["accel_scale_ppm"]["value"]) - true_scale)
    assert np.all(err < 3.0 * np.asarray(f["accel_scale_ppm"]["sigma"])), err


def test_campaign_runs_the_fit_as_process_does(sim, result):
    camp = process_campaign([sim.drop], progress=None, methods=("best", "fit"))
    (res,) = camp.results.values()
    one = _pre_gps(result, "fit", "pos_horiz_m")
    assert abs(_pre_gps(res, "fit", "pos_horiz_m") - one) < 1e-6
