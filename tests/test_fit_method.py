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


def test_fit_converges_and_stays_within_metres_before_gps(result):
    """The fit's pre-GPS position error on a tactical drop (exit to GPS acquisition, against
    truth): within a few metres (measured 0.5-0.9 m horizontal, 0.15-1.75 m vertical on three
    other seeds with the best method's start budget, experiments/fit_method.py; the best
    method 0.2-0.9 m and 0.2-1.3 m: the issue's 1.5x target met on this preset both ways)."""
    d = result.solutions["fit"].diagnostics
    assert d["converged"], d
    assert _pre_gps(result, "fit", "pos_horiz_m") < 2.0
    assert _pre_gps(result, "fit", "pos_vert_m") < 2.5


def test_fit_recovers_the_antenna_to_load_station_offset(result, sim):
    """The offset is fitted from the run-in antenna (bus and re-broadcast fixes blended): within
    3 sigma of the simulator's true offset on every axis."""
    f = result.solutions["fit"].fitted["antenna_to_load_station_m"]
    err = np.abs(np.asarray(f["value"]) - np.asarray(sim.truth["antenna_to_load_station_m"]))
    assert np.all(err < 3.0 * np.asarray(f["sigma"])), (err, f["sigma"])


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


def test_backward_run_from_gps_acquisition_retraces_the_fit(result):
    """The backward mechanization from the fitted state at GPS acquisition (the paper's
    "run the INS solution backwards") with the fitted sensor errors retraces the forward
    fitted run over the outage to the start: the same solution both ways, to the
    mechanization's round-off and Picard error (measured 0.0 m on this drop; bound 1 cm)."""
    fb = result.solutions["fit"].diagnostics["forward_backward_max_m"]
    assert fb is not None and fb < 0.01, fb
