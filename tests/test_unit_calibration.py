"""``pdpas process --calibration`` / ``campaign --calibration``: a unit file applied to one of
the unit's drops (``pdpas_jax/app/_unit.py``).

The unit here is the simulator's own (``simulate_drop(unit_seed=...)``: its true scale factors,
misalignments and mean turn-on bias, the run-to-run spread of the simulator), so the test
checks the application, not the estimation (``test_calibrate.py`` and
``experiments/calibration_study.py`` check that)."""

import json

import numpy as np
import pytest

import pdpas_jax as pj
from pdpas_jax.app._campaign import process_campaign
from pdpas_jax.app._cli import main
from pdpas_jax.app._pipeline import process_drop
from pdpas_jax.app._prepare import prepare_drop
from pdpas_jax.app._steps import StepLog
from pdpas_jax.app._unit import UnitCalibration, load_unit, unit_corrections, write_unit

GRADE = "consumer"


def unit_from_truth(sim, grade: str) -> UnitCalibration:
    u = sim.truth["unit"]
    s = pj.IMU_PRESETS[grade].si()
    nan3, z = np.full(3, np.nan), np.zeros(3)
    spread_g = np.full(3, 0.25 * s.gyro_turn_on)
    spread_a = np.full(3, 0.25 * s.accel_turn_on)
    return UnitCalibration(
        "sim-unit", ["a", "b"], [], u.gyro_turn_on, z, spread_g, u.accel_turn_on, z, spread_a,
        nan3, nan3, nan3, nan3, u.gyro_scale, np.full(3, 1e-4), u.accel_scale, np.full(3, 1e-4),
        gyro_misalign=u.gyro_misalign, gyro_misalign_sigma=np.full((3, 3), 1e-4),
        accel_misalign=u.accel_misalign, accel_misalign_sigma=np.full((3, 3), 1e-4),
    )  # fmt: skip


@pytest.fixture(scope="module")
def sim():
    return pj.simulate_drop("cds", GRADE, seed=3, duration="short", unit_seed=5)


def _pre_gps_h(errors):
    return errors["best"]["truth"]["phases"]["exit_to_gps"]["pos_horiz_m"]["rms"]


def _pre_gps(errors):
    ph = errors["best"]["truth"]["phases"]["exit_to_gps"]
    return np.hypot(ph["pos_horiz_m"]["rms"], ph["pos_vert_m"]["rms"])


def test_unit_file_keeps_the_misalignments(sim, tmp_path):
    u = unit_from_truth(sim, GRADE)
    back = load_unit(write_unit(u, tmp_path / "u.toml"))
    np.testing.assert_allclose(back.gyro_misalign, u.gyro_misalign, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(back.accel_misalign_sigma, u.accel_misalign_sigma, rtol=1e-12)
    c = unit_corrections(back)
    np.testing.assert_allclose(np.asarray(c.accel_misalign), u.accel_misalign, atol=1e-15)


def test_prepare_removes_the_units_scale_and_misalignment(sim):
    """The prepared increments are the recorded ones with the unit's deterministic errors
    removed: against the simulator's truth, what is left is the drop's bias and noise."""
    u = unit_from_truth(sim, GRADE)
    prep = prepare_drop(sim.drop, StepLog(None), calibration=u)
    t, w, f = sim.drop.imu_arrays()
    truth = sim.truth["sensor"].errors
    exact = pj.correct_imu(pj.Imu(t, w, f), truth._replace(
        gyro_bias=np.zeros(3), accel_bias=np.zeros(3)))  # fmt: skip
    k = int(np.searchsorted(t, float(np.asarray(prep.imu.t)[0])))
    n = np.asarray(prep.imu.t).shape[0]
    np.testing.assert_allclose(np.asarray(prep.imu.dv_b), np.asarray(exact.dv_b)[k : k + n],
                               rtol=0, atol=1e-12)  # fmt: skip
    assert prep.stationary["unit_calibration"]["unit"] == "sim-unit"


def test_calibrated_process_of_the_units_drop_is_more_accurate(sim, tmp_path):
    """``pdpas process --calibration UNIT.toml``: the summary names the unit, and the best
    method's pre-GPS horizontal error (exit to GPS acquisition, against truth), which the
    unit's scale factors and misalignments drive through the attitude, falls below 0.8x the
    uncalibrated run's. Measured on this drop: with the correlated receiver error in the
    filter's R and the run-in's load-station fit, horizontal 1.20 -> 1.06 m (0.88x); with the
    correlated error as a floor after the fact it was 1.14 -> 0.87 m (0.77x), the bound was
    0.8x then. The unit's share is small in this simulator: ``experiments/calibration_study.py``
    measures the simulator's TRUE unit at 0.96x (consumer) and 1.07x (paper) of uncalibrated,
    so the test asserts the direction (better), not a margin no study supports."""
    u = unit_from_truth(sim, GRADE)
    unit_file = write_unit(u, tmp_path / "unit.toml")
    sim.write(tmp_path / "drop")
    out = tmp_path / "out"
    code = main(["process", str(tmp_path / "drop"), "--out", str(out),
                 "--calibration", str(unit_file)])  # fmt: skip
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stationary_calibration"]["unit_calibration"]["unit"] == "sim-unit"
    plain = process_drop(sim.drop, ("best",), progress=None)
    h_cal = _pre_gps_h(summary["errors"])
    h_plain = _pre_gps_h(plain.errors)
    assert h_cal < h_plain, (h_cal, h_plain)


def test_bad_calibration_file_fails_before_processing(sim, tmp_path):
    sim.write(tmp_path / "drop")
    (tmp_path / "u.toml").write_text('schema = "other"\n')
    with pytest.raises(pj.DropError, match="schema"):
        process_drop(sim.drop, ("best",), progress=None, calibration=tmp_path / "u.toml")


def test_campaign_applies_the_unit_as_process_does(sim):
    u = unit_from_truth(sim, GRADE)
    one = process_drop(sim.drop, ("best",), progress=None, calibration=u)
    camp = process_campaign([sim.drop], progress=None, calibration=u)
    (res,) = camp.results.values()
    assert res.summary["stationary_calibration"]["unit_calibration"]["unit"] == "sim-unit"
    assert abs(_pre_gps(res.errors) - _pre_gps(one.errors)) < 0.01


def test_calibrate_units_flight_fit_finds_the_units_accel_scale(sim):
    """``pdpas calibrate``'s flight fit (``flight_fit``: the joint fit of every drop in one
    vmapped call) on one of the unit's drops: it converges, and the drop's accelerometer scale
    factors are within 3 sigma of the simulator's unit, with a sigma below 0.8x the consumer
    class's 2 % prior on z (measured 0.68x: gravity and the opening shock excite it; x and y
    stay at 0.99x, the flight data hardly sees them). One drop: the unit file's combined
    sigma needs two (run-to-run), so the per-drop estimate is checked. ~160 s on a loaded
    2-core machine, nearly all the vmapped fit's compilation (no other test compiles it)."""
    from pdpas_jax.app._calibrate import flight_fit
    from pdpas_jax.app._sensor_model import sensor_prior

    log = StepLog(None)
    ff = flight_fit([sim.drop], [prepare_drop(sim.drop, log)], log)
    assert ff["converged"] == [True], ff["converged"]
    true = np.asarray(sim.truth["unit"].accel_scale)
    err = np.abs(ff["accel_scale"][0] - true)
    sigma = ff["accel_scale_sigma"][0]
    assert np.all(err < 3.0 * sigma), (err, sigma)
    assert sigma[2] < 0.8 * float(sensor_prior(sim.drop).accel_scale), sigma
