"""The real-time filter's answers to its innovations (``pdpas_jax.app._innovations``): the
recursive scale of the receiver's noise, and the recovery of a filter whose gate has shut."""

import dataclasses

import jax
import numpy as np
import pytest

import pdpas_jax.app._innovations as I
from pdpas_jax import geodetic_to_ned, simulate_drop
from pdpas_jax.app._cli import main
from pdpas_jax.app._innovations import MeasurementAdapter, recovery_variances
from pdpas_jax.app._realtime import RealtimeEstimator, replay, replay_inputs

GATE = np.array([np.inf, 15.1, 18.4, 21.1])  # chi-square 0.9999 quantiles for 0..3 rows


def _closed_loop(true_scale, chunks=300, fixes_per_chunk=5, seed=0, state=1.0):
    """Feed the adapter the NIS a filter would see when the receiver's true variance is
    ``true_scale`` (position, velocity) times the stated one and the filter uses the adapter's
    scale (H P H^T neglected: NIS = chi2(3) * true / used); ``state``: a factor on both
    blocks' innovation variance that only the process noise's scale answers (a state that
    drifted further than its covariance: NIS * state / q_scale)."""
    rng = np.random.default_rng(seed)
    ad = MeasurementAdapter()
    true_scale = np.asarray(true_scale, float)
    for c in range(chunks):
        chi2 = np.sum(rng.standard_normal((fixes_per_chunk, 2, 3)) ** 2, axis=2)
        nis = chi2 * true_scale / ad.scale * max(state / ad.q_scale, 1.0)
        ad.update(float(c), nis, np.full((fixes_per_chunk, 2), 3), GATE)
    return ad


def test_adapter_finds_an_understated_velocity_noise_and_leaves_the_position_alone():
    ad = _closed_loop((1.0, 9.0))
    assert ad.scale[0] == 1.0
    assert 9.0 / 1.6 < ad.scale[1] < 9.0 * 1.6, ad.scale
    assert ad.changes[1] >= 3  # at most a doubling per test: several steps to 9


def test_both_blocks_inconsistent_move_the_process_noise_not_the_receiver():
    ad = _closed_loop((1.0, 1.0), state=6.0)
    assert np.all(ad.scale == 1.0)
    assert 6.0 / 1.6 < ad.q_scale < 6.0 * 1.6, ad.q_scale
    assert ad.changes[2] >= 2


def test_adapter_raises_only_and_keeps_a_consistent_noise():
    ad = _closed_loop((1.0, 1.0))
    assert np.all(ad.scale < 1.5) and ad.q_scale < 1.5
    # a conservative receiver (stated variance 10x the true one): kept, never lowered
    assert np.all(_closed_loop((0.1, 0.1)).scale == 1.0)


def test_one_outlier_moves_the_scale_at_most_one_step():
    ad = MeasurementAdapter()
    rng = np.random.default_rng(1)
    for c in range(40):
        nis = np.sum(rng.standard_normal((5, 2, 3)) ** 2, axis=2)
        if c == 20:
            nis[0, 1] = 1e6  # one wild velocity fix (rejected by the gate)
        ad.update(float(c), nis, np.full((5, 2), 3), GATE)
    assert ad.scale[1] <= I.MAX_STEP


def test_recovery_variances_cover_the_innovation():
    var = recovery_variances(
        np.array([30.0, -40.0, 5.0]), np.array([2.0, np.nan, 0.0]), np.full(3, 2.0), np.full(3, 0.1)
    )
    assert var.shape == (9,)
    np.testing.assert_allclose(var[:3], 4.0 * (np.array([900.0, 1600.0, 25.0]) + 4.0))
    np.testing.assert_allclose(var[3:6], 4.0 * (np.array([4.0, 0.0, 0.0]) + 0.01))
    np.testing.assert_allclose(var[6:], I.RECOVER_ATT_SIGMA_RAD**2)


@pytest.fixture(scope="module")
def gap_drop():
    """A simulated drop whose IMU record loses 2 s under canopy, 2 s after GPS acquisition
    (not bridged: the filter's one step over the gap adds 2 s of gravity without the specific
    force, a ~20 m/s velocity error its covariance does not admit)."""
    sim = simulate_drop("cds", "tactical", seed=7, duration="short")
    a = float(sim.truth["t_gps_reacquired"]) + 2.0
    imu = sim.drop.imu
    keep = ~((imu["t"] > a) & (imu["t"] < a + 2.0))
    return sim, dataclasses.replace(sim.drop, imu=imu[keep].reset_index(drop=True)), a + 2.0


def _replay_errors(sim, drop):
    est = RealtimeEstimator.from_drop(drop, chunk_s=1.0)
    imu, gps = replay_inputs(drop, est)
    outs = replay(est, imu, gps)
    rows = jax.tree.map(lambda *xs: np.concatenate(xs), *(o.rows for o in outs))
    truth = drop.truth
    ref = np.stack([np.interp(rows.nav.t, truth["t"], truth[c]) for c in "ne"], axis=1)
    r = np.asarray(geodetic_to_ned(rows.nav.lat_rad, rows.nav.lon_rad, rows.nav.h_m, est.origin))
    return est, outs, rows.nav.t, np.hypot(*(r[:, :2] - ref).T)


def test_recovery_reopens_the_gate_after_an_imu_gap(gap_drop, monkeypatch):
    sim, drop, after = gap_drop
    est, outs, t, h = _replay_errors(sim, drop)
    assert len(est.recoveries) >= 1 and after < est.recoveries[0] < after + 10.0
    late = t > est.recoveries[-1] + 5.0
    assert late.sum() > 1000
    assert float(np.sqrt(np.mean(h[late] ** 2))) < 5.0
    # without the recovery the gate stays shut and the estimate walks away
    monkeypatch.setattr("pdpas_jax.app._realtime.RECOVER_FIXES", 10**9)
    est0, outs0, t0, h0 = _replay_errors(sim, drop)
    assert est0.recoveries == []
    assert sum(o.fixes_rejected for o in outs0) > 3 * sum(o.fixes_rejected for o in outs)
    assert float(np.sqrt(np.mean(h0[t0 > est.recoveries[-1] + 5.0] ** 2))) > 50.0


def test_cli_replay_adapts_the_noise_when_asked(gap_drop, tmp_path, capsys):
    sim = gap_drop[0]
    folder = tmp_path / "drop"
    sim.write(folder)
    assert main(["replay", str(folder), "--adapt-noise"]) == 0
    out = capsys.readouterr().out
    assert "receiver noise adapted to the innovations: sigma x 1.00 (position)" in out


def test_cli_replay_says_when_the_stated_noise_looks_too_small(gap_drop, tmp_path, capsys):
    sim = gap_drop[0]
    gps = sim.drop.gps
    cols = [c for c in gps.columns if c.startswith("vel_sigma")]
    assert cols
    bad = dataclasses.replace(sim.drop, gps=gps.assign(**{c: gps[c] / 20.0 for c in cols}))
    from pdpas_jax import write_drop

    write_drop(tmp_path / "drop", bad)
    assert main(["replay", str(tmp_path / "drop")]) == 0
    out = capsys.readouterr().out
    assert "velocity fixes rejected: the receiver's stated velocity noise may be too small" in out
    assert "--gps-latency" not in out.split("rejected:")[-1]  # a drop's fixes carry their times
