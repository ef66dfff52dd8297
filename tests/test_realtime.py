"""The operational estimator: simulate -> stream chunk by chunk -> compare with truth and batch.

Two short simulated CDS drops (tactical IMU, seeds 7 and 8) with a 10 s jamming outage from
34 s to 44 s after exit, after the receiver has reacquired (26-31 s after exit). The estimator
starts at first motion from the aircraft's 1553 state and the stationary biases, coasts from
exit to reacquisition (26-31 s, no GPS) and through the jamming, and is fed 1 s chunks.

Coverage criterion (the stated level): in each outage of each drop, for each horizontal axis,
at least 90 % of the samples have ``|error| <= 3 sigma`` (Gaussian: 99.7 %; the margin allows
for the correlated errors of one drop). So that the check is not vacuous, the sigma must also
grow in the outage and the error must be a visible fraction of it.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pdpas_jax import GpsFixes, ekf_filter, geodetic_to_ned, simulate_drop
from pdpas_jax.app._cli import main
from pdpas_jax.app._realtime import (
    RealtimeEstimator,
    chunks_by_time,
    compilations,
    errors_against_truth,
    latency_table,
    replay,
    replay_inputs,
)

SEEDS = (7, 8)
JAM_AFTER_EXIT_S = (34.0, 44.0)
R_EARTH = 6.36e6  # m, to express a latitude difference in metres (approximately)


def _rows(outs):
    return jax.tree.map(lambda *xs: np.concatenate(xs), *(o.rows for o in outs))


@pytest.fixture(scope="module")
def drops():
    runs = []
    traced_before = compilations()  # other tests of this process may have traced other lengths
    for seed in SEEDS:
        sim = simulate_drop(
            "cds", "tactical", seed=seed, duration="short", jamming=[JAM_AFTER_EXIT_S]
        )
        est = RealtimeEstimator.from_drop(sim.drop, chunk_s=1.0)
        imu, gps = replay_inputs(sim.drop, est)
        outs = replay(est, imu, gps)
        runs.append(dict(sim=sim, est=est, imu=imu, gps=gps, outs=outs, traced=traced_before))
    return runs


def _errors(run):
    rows = _rows(run["outs"])
    truth = run["sim"].drop.truth
    t = rows.nav.t
    ref = np.stack([np.interp(t, truth["t"], truth[c]) for c in ("n", "e", "d")], axis=1)
    r = np.asarray(
        geodetic_to_ned(rows.nav.lat_rad, rows.nav.lon_rad, rows.nav.h_m, run["est"].origin)
    )
    return t, r - ref, rows.sigma


def test_sigma_covers_the_error_through_exit_and_jamming(drops):
    ratios = []
    for run in drops:
        T = run["sim"].truth
        t, err, sigma = _errors(run)
        outages = {
            "exit": (T["t_exit"], T["t_gps_reacquired"]),
            "jamming": tuple(T["jamming"][0]),
        }
        for name, (a, b) in outages.items():
            sel = (t > a) & (t <= b)
            assert sel.sum() > 1000, name  # at least 5 s of samples
            for axis in (0, 1):
                within = np.mean(np.abs(err[sel, axis]) <= 3.0 * sigma[sel, axis])
                assert within >= 0.90, (T["seed"], name, axis, within)
            ratios.append(np.abs(err[sel, :2]) / sigma[sel, :2])
        # Honestly growing: the sigma at reacquisition is many times the sigma at exit.
        k_exit, k_reacq = np.searchsorted(t, [T["t_exit"], T["t_gps_reacquired"]])
        assert sigma[k_reacq - 1, 0] > 5.0 * sigma[k_exit, 0]
        assert sigma[k_reacq - 1, 0] < 150.0
    # Not vacuous: the error is a real fraction of the stated sigma (measured: about 0.3).
    assert np.median(np.concatenate(ratios)) > 0.05


def test_corrects_when_gps_returns(drops):
    for run in drops:
        T = run["sim"].truth
        t, err, sigma = _errors(run)
        for back in (T["t_gps_reacquired"], T["jamming"][0][1]):
            k = np.searchsorted(t, back + 5.0)
            horiz = np.hypot(err[k, 0], err[k, 1])
            assert horiz < 6.0, (T["seed"], back, horiz)
            assert sigma[k, 0] < 6.0
        assert sum(o.fixes_applied for o in run["outs"]) > 50
        assert sum(o.fixes_rejected for o in run["outs"]) == 0
        # Exit is detected within 0.5 s after the true exit (fixes are used after it).
        assert 0.0 <= run["est"].exit_t - T["t_exit"] < 0.5


def test_streaming_equals_batch_filter(drops):
    run = drops[0]
    est, imu, gps = run["est"], run["imu"], run["gps"]
    initial, cov0, noise, lever, errors = est.filter_args
    k0 = est.start_index
    record = jax.tree.map(lambda x: jnp.asarray(x[k0:]), imu)
    used = gps.t > est.exit_t + 0.5
    fixes = GpsFixes(*(jnp.asarray(np.asarray(x)[used]) for x in gps))
    batch = jax.jit(ekf_filter)(initial, cov0, record, fixes, noise, lever, errors=errors)
    batch = jax.tree.map(np.asarray, batch)
    rows = _rows(run["outs"])
    np.testing.assert_array_equal(rows.nav.t, batch.nav.t[1:])
    assert np.max(np.abs(rows.nav.lat_rad - batch.nav.lat_rad[1:])) * R_EARTH < 1e-6
    assert np.max(np.abs(rows.nav.lon_rad - batch.nav.lon_rad[1:])) * R_EARTH < 1e-6
    np.testing.assert_allclose(rows.nav.h_m, batch.nav.h_m[1:], rtol=0, atol=1e-6)
    np.testing.assert_allclose(rows.nav.v_n, batch.nav.v_n[1:], rtol=0, atol=1e-8)
    np.testing.assert_allclose(rows.sigma[:, 3:], batch.sigma[1:, 3:], rtol=1e-8)
    np.testing.assert_array_equal(rows.updates.applied, batch.updates.applied[1:])
    np.testing.assert_allclose(
        np.asarray(est.filter_state.cov), batch.final.cov, rtol=1e-8, atol=1e-20
    )


def test_irregular_packets_equal_regular_chunks(drops):
    """A live feed delivers packets of any size: split into compiled steps, fixes later than
    the packet held for the next one; the result equals the regular 1 s chunks to rounding."""
    run = drops[1]
    est = RealtimeEstimator.from_drop(run["sim"].drop, chunk_s=1.0)
    imu, gps = run["imu"], run["gps"]
    t = imu.t
    rng = np.random.default_rng(0)
    a = est.start_index + 1
    outs = []
    while a < t.size:
        b = min(a + int(rng.integers(1, 450)), t.size)
        # The fixes up to slightly past the packet: the late one must wait for the next.
        g_sel = (gps.t > t[a - 1]) & (gps.t <= t[b - 1] + 0.1)
        g_sel &= gps.t > (outs[-1].state.t + 0.1 if outs else -np.inf)
        packet = type(imu)(t[a:b], imu.dtheta_b[a:b], imu.dv_b[a:b])
        outs.append(est.step(packet, GpsFixes(*(x[g_sel] for x in gps))))
        a = b
    ref, got = _rows(run["outs"]), _rows(outs)
    np.testing.assert_array_equal(got.nav.t, ref.nav.t)
    np.testing.assert_allclose(got.nav.v_n, ref.nav.v_n, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(got.updates.applied, ref.updates.applied)
    assert est.late_fixes == 0


def test_compiles_once(drops):
    # Two drops and the irregular packets: one compilation for every step of this chunk length
    # (none where an earlier test of the process traced it already).
    assert compilations() - drops[0]["traced"] <= 1
    lat = latency_table(drops[0]["outs"], 1.0)
    assert lat["chunks"] > 50 and lat["median_s"] < lat["first_chunk_s"]


def test_errors_against_truth_by_phase(drops):
    run = drops[0]
    table = errors_against_truth(run["est"], run["outs"], run["sim"].drop.truth)
    assert set(table) == {"aircraft", "coasting", "gps", "all"}
    assert table["aircraft"]["horiz_rms_m"] < 3.0  # the aircraft IC: 2.5 m 1-sigma per axis
    assert table["gps"]["horiz_rms_m"] < 6.0


def test_cli_replay_prints_the_latency_table(drops, tmp_path, capsys):
    folder = drops[0]["sim"].write(tmp_path / "drop")
    assert main(["replay", str(folder), "--chunk-s", "1.0"]) == 0
    out = capsys.readouterr().out
    assert "latency per chunk (ms)" in out and "real-time factor" in out
    assert "within 3 sigma" in out and "coasting" in out
    assert main(["replay", str(folder), "--chunk-s", "0"]) == 2


def test_step_rejects_time_going_backwards(drops):
    run = drops[0]
    est = RealtimeEstimator.from_drop(run["sim"].drop, chunk_s=1.0)
    chunk, fixes = next(chunks_by_time(run["imu"], run["gps"], est.state_t, est.chunk_len))
    est.step(chunk, fixes)
    with pytest.raises(ValueError, match="increase"):
        est.step(chunk, fixes)
