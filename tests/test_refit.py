"""``pdpas refit`` on a simulated CDS drop: angles at the window starts against the simulator's
truth, one compilation for every window, the JSON contract, and bad windows (exit 2).

The drop is a short CDS mission released from 600 m so that the canopy descent has about
47 s of GPS (a tactical IMU); 10 s windows see enough swinging under the canopy to observe yaw
to 0.4-0.5 deg (the fit's own sigma). Roll and pitch carry the horizontal accelerometer bias
that the stationary span cannot separate from tilt (3 mg turn-on: up to 0.17 deg).
"""

import json

import numpy as np
import pytest

from pdpas_jax import simulate_drop
from pdpas_jax.app._cli import main
from pdpas_jax.app._refit import parse_window, refit_drop


@pytest.fixture(scope="module")
def sim():
    return simulate_drop("cds", "tactical", seed=3, duration="short", drop_agl_m=600.0)


@pytest.fixture(scope="module")
def folder(sim, tmp_path_factory):
    root = tmp_path_factory.mktemp("refit")
    sim.write(root / "drop")
    return root


def _truth_rpy(sim, t_abs):
    tr = sim.drop.truth
    k = np.searchsorted(tr["t"].to_numpy(), t_abs - sim.drop.epoch)
    return tr[["roll_deg", "pitch_deg", "yaw_deg"]].to_numpy()[k]


@pytest.fixture(scope="module")
def cli_run(sim, folder):
    ep = sim.drop.epoch
    t0 = ep + sim.truth["t_gps_reacquired"] + 12.0
    t1 = ep + sim.truth["t_impact"] - 10.0
    out = folder / "fits.json"
    code = main(
        ["refit", str(folder / "drop"), "--window", f"{t0}:{t1}", "--every", "10",
         "--json", str(out), "--plot", str(folder / "fits.png")]
    )  # fmt: skip
    return code, json.loads(out.read_text()), t0, t1


def test_refit_yaw_within_a_degree_after_gps(cli_run, sim):
    code, doc, t0, t1 = cli_run
    assert code == 0
    fits = doc["fits"]
    assert len(fits) == int(np.ceil((t1 - t0) / 10.0)) >= 2
    assert all(f["fitted"] for f in fits)
    for f in fits:
        err = (np.array(f["rpy_deg"]) - _truth_rpy(sim, f["t0"]) + 180.0) % 360.0 - 180.0
        assert abs(err[2]) < 1.0, (f["t0"], err, f["sigma_rpy_deg"])
        assert np.all(np.abs(err[:2]) < 0.5), (f["t0"], err)
        assert f["sigma_rpy_deg"][2] < 1.0
        assert set(f) >= {"t0", "t1", "rpy_deg", "sigma_rpy_deg", "ms"}
    assert doc["sensor_errors"] == "best"  # the default: the best method's corrections


def test_refit_compiles_once_and_every_window_has_one_shape(cli_run):
    _, doc, _, _ = cli_run
    # The module-level fixture compiled the one window shape; the JSON says how many times.
    assert doc["compilations"] <= 1
    assert doc["lead_in_fits"] >= 1  # the window starts after GPS acquisition: a warm chain


@pytest.fixture(scope="module")
def again(sim, cli_run):
    ep = sim.drop.epoch
    t0 = ep + sim.truth["t_gps_reacquired"] + 2.0
    return refit_drop(sim.drop, t0, t0 + 30.0, 10.0)


def test_refit_again_reuses_the_compilation_and_is_fast(again):
    res = again
    assert res.compiles == 0  # compiled by the CLI run above (same window shape)
    assert len(res.fits) == 3 and res.lead_in == 0
    ms = [f["ms"] for f in res.fits]
    # About 14 ms on an idle core (2,001 samples); the shared CI machine gets a margin.
    assert np.median(ms) < 150.0, ms


def test_refit_sigma_takes_up_the_corrections_uncertainty(again):
    """The fit's angles move with an error of the applied sensor corrections as its
    first-order sensitivity says (checked by re-fitting increments with a known error: a
    gyro triad rotation and a symmetric gyro misalignment about z, which yaw follows, a
    scale factor, an accelerometer bias), and the reported sigma adds that sensitivity times
    the corrections' sigmas to the fit's own in quadrature. The fit's own sigma alone (the old
    one) misses it."""
    import pdpas_jax as pj
    from pdpas_jax.app._refit import CORRECTION_GROUPS, _compiled_for, perturbed_imu, window_config

    problem, sigma_c = again.problems[-1]
    exe = _compiled_for(window_config(again.window_samples)).compile(problem, sigma_c)
    base = problem._replace(
        imu=pj.correct_imu(problem.imu, problem.errors), errors=pj.SensorErrors.zeros()
    )
    fit0, _, (sens, cov_c) = exe(base, sigma_c)
    delta = np.zeros(24)
    delta[[14, 20, 8, 3]] = [10e-3, 10e-3, 1e-2, 0.05]  # rad, rad, -, m/s^2
    fit1 = exe(base._replace(imu=perturbed_imu(base.imu, delta)), sigma_c)[0]
    moved = np.asarray(fit1.rpy - fit0.rpy)
    predicted = np.asarray(sens)[:3] @ delta
    assert abs(predicted[2]) > 1e-2  # yaw follows the rotations about z (~1:1 when level)
    np.testing.assert_allclose(moved[:2], predicted[:2], rtol=0.1, atol=1e-4)
    # Yaw (sigma 0.44 deg here) moves 0.70 of the prediction: the window fit stops after one
    # or two damped LM steps (dtol), short of the minimum along its weakest direction (the
    # first-order model matched a converged jacfwd sensitivity to a few % on a window where it
    # converged).
    assert 0.5 < moved[2] / predicted[2] < 1.1
    f = again.fits[-1]
    var_c = np.rad2deg(np.sqrt(np.diagonal(np.asarray(cov_c))[:3])) ** 2
    total = np.sqrt(np.square(f["sigma_rpy_fit_deg"]) + var_c)
    np.testing.assert_allclose(f["sigma_rpy_deg"], total, rtol=1e-9)
    parts = f["sigma_rpy_corrections_deg"]
    np.testing.assert_allclose(
        np.sum([np.square(parts[g]) for g in CORRECTION_GROUPS], axis=0), var_c, rtol=1e-9
    )
    assert np.all(np.array(f["sigma_rpy_deg"]) > np.array(f["sigma_rpy_fit_deg"]))


def test_chained_prior_grows_by_the_gyro_errors():
    from pdpas_jax.app._refit import PRIOR_RPY_DEG, chained_prior

    sigma_c = np.zeros(24)
    sigma_c[0:3] = [1e-5, 2e-5, 0.5e-5]  # gyro bias, rad/s: the largest counts
    sigma_c[6:9] = 1e-3  # gyro scale factor
    sigma_c[12:15] = 2e-3  # gyro triad rotation, rad
    sigma_c[18:21] = 1e-3  # symmetric gyro misalignment, rad
    var_fit = np.deg2rad([0.1, 0.2, 0.5]) ** 2
    got = chained_prior(var_fit, sigma_c, 6.0, 2.0)
    grow = (2e-5 * 6.0) ** 2 + (4e-3 * 2.0) ** 2
    np.testing.assert_allclose(got, np.rad2deg(np.sqrt(var_fit + grow)), rtol=1e-12)
    assert np.all(got > np.rad2deg(np.sqrt(var_fit)))
    # never wider than the wide prior
    assert np.all(chained_prior(np.ones(3), sigma_c, 6.0, 2.0) == np.asarray(PRIOR_RPY_DEG))


def test_chain_disagrees_by_chi_square():
    from pdpas_jax.app._refit import chain_disagrees

    prior, data = np.array([0.1, 0.1, 1.0]), np.array([0.1, 0.1, 1.0])
    # a move's spread where the prior is right: p^2 / sqrt(p^2 + s^2) = p / sqrt(2) here
    assert not chain_disagrees([0.07, -0.07, 179.3], [0.0, 0.0, -179.3], prior, data)  # +-180
    assert chain_disagrees([0.36, 0.0, 10.0], [0.0, 0.0, 10.0], prior, data)  # 5.1 spreads
    assert not chain_disagrees([0.14, 0.14, 11.4], [0.0, 0.0, 10.0], prior, data)  # chi2 11.9
    assert chain_disagrees([0.0, 0.0, 12.9], [0.0, 0.0, 10.0], prior, data)  # 4.1 spreads
    # a yaw the window does not show (data sigma 1e150) does not count, however it moved
    assert not chain_disagrees([0.0, 0.0, 12.9], [0.0, 0.0, 10.0], prior, [0.1, 0.1, 1e150])
    # a narrow prior moves little where it is wrong: the small move still tells
    assert chain_disagrees([0.0, 0.0, 10.0 + 5.0 * 1e-4], [0.0, 0.0, 10.0], [1, 1, 1e-3],
                           [1, 1, 0.5])  # fmt: skip


@pytest.fixture(scope="module")
def unchained(sim, cli_run):
    _, _, t0, t1 = cli_run
    return refit_drop(sim.drop, t0, t1, 10.0, chain=False)


def test_the_chain_accumulates_what_the_windows_show(cli_run, unchained, sim):
    _, doc, _, _ = cli_run
    assert doc["chain"] is True and unchained.info["chain"] is False
    chained, alone = doc["fits"], unchained.fits
    assert [f["t0"] for f in chained] == [f["t0"] for f in alone]
    assert not any(f["chain_broken"] for f in chained)
    y_chain = np.array([f["sigma_rpy_fit_deg"][2] for f in chained])
    y_alone = np.array([f["sigma_rpy_fit_deg"][2] for f in alone])
    # every window knows its yaw at least as well with the windows before it, the last better
    assert np.all(y_chain <= y_alone * 1.001), (y_chain, y_alone)
    assert y_chain[-1] < 0.9 * y_alone[-1], (y_chain, y_alone)
    assert all(f["prior_rpy_deg"][2] < 10.0 for f in chained)  # chained after the lead-in
    assert all(f["prior_rpy_deg"] == [5.0, 5.0, 10.0] for f in alone)
    for f in chained:  # and the errors stay within 2 of the sigma that says so
        err = (np.array(f["rpy_deg"]) - _truth_rpy(sim, f["t0"]) + 180.0) % 360.0 - 180.0
        assert abs(err[2]) < 2.0 * f["sigma_rpy_deg"][2], (f["t0"], err, f["sigma_rpy_deg"])


def test_a_chain_that_disagrees_is_fitted_again_from_the_wide_prior(sim, cli_run, monkeypatch):
    # the chain's warm start turned 20 deg in yaw at every window (as a wrong chain would be):
    # the windows' data disagree with the chained prior, and each is fitted again from the
    # wide prior, so the error does not carry on
    import jax.numpy as jnp

    import pdpas_jax as pj
    from pdpas_jax.app import _refit

    real = _refit._state_at
    turn = pj.quat_from_rpy(jnp.deg2rad(jnp.array([0.0, 0.0, 20.0])))

    def turned(traj, k):
        s = real(traj, k)
        return s._replace(q_nb=pj.quat_multiply(turn, s.q_nb))

    monkeypatch.setattr(_refit, "_state_at", turned)
    _, _, t0, t1 = cli_run
    res = refit_drop(sim.drop, t0, t1, 10.0)
    assert all(f["chain_broken"] for f in res.fits)
    for f in res.fits:
        assert f["prior_rpy_deg"] == [5.0, 5.0, 10.0]
        err = (np.array(f["rpy_deg"]) - _truth_rpy(sim, f["t0"]) + 180.0) % 360.0 - 180.0
        assert abs(err[2]) < 1.5, (f["t0"], err)


@pytest.mark.parametrize(
    "window, message",
    [("12", "T0:T1"), ("5:3", "T1 > T0"), ("a:b", "T0:T1"), ("0:10", "outside")],
)
def test_bad_window_exits_2_with_a_message(folder, capsys, window, message):
    code = main(["refit", str(folder / "drop"), "--window", window])
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and "pdpas refit: error" in err


def test_parse_window():
    assert parse_window("1.5:7") == (1.5, 7.0)


def test_corrected_by_track_inverts_the_filters_sensor_model():
    """Increments made from true ones by the filter's sensor model (the stationary span's
    matrix ``M``, then per-sample scale factors ``s`` and triad rotations ``mu``, then biases)
    are recovered by :func:`corrected_by_track` to second order in ``s`` and ``mu``; without
    the scale/rotation track it is :func:`pdpas_jax.correct_imu` with per-sample biases."""
    import pdpas_jax as pj
    from pdpas_jax.app._refit import corrected_by_track

    rng = np.random.default_rng(7)
    n = 400
    t = np.arange(n) * 0.005
    true = [rng.normal(size=(n, 3)) * 0.01 for _ in range(2)]
    z3 = np.zeros(3)
    mis = rng.normal(size=(3, 3)) * 1e-3
    errors = pj.SensorErrors(z3, z3, rng.normal(size=3) * 1e-3, z3, mis, np.zeros((3, 3)))
    bias = [rng.normal(size=(n, 3)) * 1e-3 for _ in range(2)]
    sensor = rng.normal(size=(n, 12)) * 1e-3
    measured = []
    for k, (x, b) in enumerate(zip(true, bias, strict=True)):
        sc, mi = (errors.gyro_scale, errors.gyro_misalign) if k == 0 else (z3, np.zeros((3, 3)))
        M = np.eye(3) + np.diag(sc) + mi * (1 - np.eye(3))
        s_k, mu_k = sensor[:, 3 * k : 3 * k + 3], sensor[:, 6 + 3 * k : 9 + 3 * k]
        y = x + s_k * x + np.cross(mu_k, x)  # first order: (I + S + [mu x]) x
        measured.append(y @ M.T + b * 0.005)
    imu = pj.Imu(t, measured[0], measured[1])
    track = {"gyro_bias": bias[0], "accel_bias": bias[1], "sensor": sensor}
    got = corrected_by_track(imu, errors, track)
    for g, x in zip((got.dtheta_b, got.dv_b), true, strict=True):
        rel = np.abs(np.asarray(g) - x).max() / np.abs(x).max()
        assert 1e-8 < rel < 2e-5  # second-order residue of the first-order model, ~(1e-3)^2
    plain = corrected_by_track(imu, errors, {"gyro_bias": bias[0], "accel_bias": bias[1]})
    ref = pj.correct_imu(imu, errors._replace(gyro_bias=bias[0], accel_bias=bias[1]))
    np.testing.assert_allclose(np.asarray(plain.dtheta_b), np.asarray(ref.dtheta_b), atol=1e-15)
    np.testing.assert_allclose(np.asarray(plain.dv_b), np.asarray(ref.dv_b), atol=1e-15)


def _shared_log(name: str):
    from pathlib import Path

    for p in Path(__file__).resolve().parents:  # a git worktree sits deeper than the checkout
        if (p / "shared" / "data" / name).is_dir():
            return p / "shared" / "data" / name
    return None


PX4_LOG = _shared_log("px4-log376")


@pytest.mark.skipif(PX4_LOG is None, reason="shared PX4 log not available")
def test_refit_of_a_real_flight_across_a_logger_dropout(tmp_path, capsys):
    # PX4 log 376 (../shared/data/px4-log376, BSD 3-clause, Lorenz Meier: see its LICENSE) has
    # IMU dropouts of up to 2.2 s: refit bridges them as pdpas process does (it stopped with
    # "IMU gap of 2.24158 s" before), with the stationary biases (run_best does not bridge)
    folder = tmp_path / "px4"
    assert main(["import", "px4", str(PX4_LOG), "--out", str(folder)]) == 0
    out = tmp_path / "fits.json"
    with pytest.warns(UserWarning, match="bridged IMU gaps"):
        code = main(["refit", str(folder), "--window", "755:775", "--every", "5",
                     "--json", str(out)])  # fmt: skip
    assert code == 0, capsys.readouterr().err[-2000:]
    doc = json.loads(out.read_text())
    assert doc["sensor_errors"] == "stationary" and doc["chain"] is True
    fits = [f for f in doc["fits"] if f["fitted"]]
    assert len(fits) == 4  # 763.5-765.7 s is inside the second window: bridged, fitted
    for f in fits:
        assert np.all(np.isfinite(f["rpy_deg"])) and np.all(np.isfinite(f["sigma_rpy_deg"]))
        assert abs(f["rpy_deg"][0]) < 20.0 and abs(f["rpy_deg"][1]) < 20.0  # a level flight
