"""The best method's check of its fitted scale factors and misalignments against the prior of
the sensor's datasheet class (``_best.sensor_prior_check``): quiet on simulated sensors drawn
from their class, a warning where the fit absorbs an error no such sensor has."""

import dataclasses

import numpy as np
import pytest

from pdpas_jax import simulate_drop
from pdpas_jax.app import StepLog, process_drop
from pdpas_jax.app._best import PRIOR_Z_REPORT, sensor_prior_check


def test_check_names_the_worst_state_and_counts_the_others():
    prior = np.full(12, 0.02)
    values = np.zeros(12)
    values[4] = 0.4  # accel scale y: 20 sigma
    values[10] = 0.11  # accel misalignment y: 5.5 sigma
    values[0] = 0.09  # gyro scale x: 4.5 sigma, not reported
    check = sensor_prior_check(values, prior)
    assert [b["state"] for b in check["beyond"]] == ["accel scale y", "accel misalignment y"]
    assert check["max_prior_z"] == pytest.approx(20.0)
    assert "accel scale y is 400000 ppm, 20 times the prior sigma" in check["warning"]
    assert "2 state(s) beyond 5" in check["warning"]
    quiet = sensor_prior_check(np.full(12, 0.9 * PRIOR_Z_REPORT * 0.02), prior)
    assert quiet["beyond"] == [] and quiet["warning"] is None


@pytest.fixture(scope="module")
def drops():
    sim = simulate_drop("cds", "tactical", seed=3, duration="short")
    # the gyro's z axis reading 30 % high: no tactical sensor's scale factor (the class
    # prior's sigma is 5000 ppm; the fit, held by that prior, moves to ~4 %)
    imu = sim.drop.imu.assign(dthz=sim.drop.imu["dthz"] * 1.3)
    return sim.drop, dataclasses.replace(sim.drop, imu=imu)


def test_quiet_on_a_sensor_of_its_class_and_warns_on_one_that_is_not(drops):
    good, bad = drops
    res = process_drop(good, ("best",), progress=None, log=StepLog(None))
    check = res.solutions["best"].diagnostics["sensor_prior_check"]
    assert check["beyond"] == [] and check["max_prior_z"] < PRIOR_Z_REPORT
    assert not any("prior sigma" in w for w in res.summary["warnings"])
    res = process_drop(bad, ("best",), progress=None, log=StepLog(None))
    check = res.solutions["best"].diagnostics["sensor_prior_check"]
    worst = max(check["beyond"], key=lambda b: b["z"])
    assert worst["state"] == "gyro scale z" and 0.025 < worst["value"] < 0.35
    assert any("gyro scale z" in w for w in res.summary["warnings"])
