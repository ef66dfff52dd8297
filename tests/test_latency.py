"""The GPS latency of a flight's fixes (pdpas_jax.app._latency): estimated from a record whose
fixes are stamped a known time after they were measured, and left alone where there is none or
nothing shows it (no manoeuvre)."""

import types

import numpy as np
import pytest

from pdpas_jax._estimation.gps import GpsFixes
from pdpas_jax.app._latency import G_N, correct_latency, estimate_latency, imu_velocity

RATE = 100.0  # Hz, IMU
T = 120.0  # s


def _velocity(t, manoeuvre=True):
    """NED velocity of a vehicle turning and accelerating (or flying straight and level)."""
    if not manoeuvre:
        return np.column_stack([np.full_like(t, 12.0), np.full_like(t, -3.0), np.zeros_like(t)])
    return np.column_stack([8.0 * np.sin(0.3 * t) + 0.5 * np.sin(1.1 * t),
                            6.0 * np.cos(0.2 * t), 0.3 * np.sin(0.5 * t)])  # fmt: skip


def _record(latency_s, manoeuvre=True, seed=0, sigma=0.05):
    """IMU increments (level, body = NED), the solution's samples and 5 Hz fixes stamped
    ``latency_s`` after they measured the velocity (white noise ``sigma``)."""
    t = np.arange(0.0, T, 1.0 / RATE)
    v = _velocity(t, manoeuvre)
    dv_b = np.zeros_like(v)
    dv_b[1:] = np.diff(v, axis=0)
    dv_b[1:, 2] -= G_N / RATE  # specific force: acceleration less gravity
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    t_meas = np.arange(1.0, T - 1.0, 0.2)
    rng = np.random.default_rng(seed)
    v_fix = _velocity(t_meas, manoeuvre) + sigma * rng.standard_normal((len(t_meas), 3))
    n = len(t_meas)
    fixes = GpsFixes(t_meas + latency_s, np.zeros(n), np.zeros(n), np.zeros(n), v_fix,
                     np.full(n, 1.0), np.full(n, sigma))  # fmt: skip
    nav = types.SimpleNamespace(t=t, q_nb=q)
    smooth = types.SimpleNamespace(nav=nav, accel_bias=np.zeros((len(t), 3)))
    imu = types.SimpleNamespace(t=t, dv_b=dv_b)
    return smooth, imu, fixes, v


def test_imu_velocity_integrates_the_increments():
    smooth, imu, _, v = _record(0.0)
    V = imu_velocity(smooth.nav.t, smooth.nav.q_nb, imu.dv_b, smooth.accel_bias)
    np.testing.assert_allclose(V, v - v[0], atol=1e-9)
    # a yawed body: the same NED increments resolved through the attitude
    yaw = 0.7
    q = np.tile([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)], (len(v), 1))
    c, s = np.cos(yaw), np.sin(yaw)
    dv_b = imu.dv_b.copy()
    dv_b[:, :2] = dv_b[:, :2] @ np.array([[c, -s], [s, c]])  # C_bn = C_nb^T about z
    np.testing.assert_allclose(imu_velocity(smooth.nav.t, q, dv_b, smooth.accel_bias), v - v[0],
                               atol=1e-9)  # fmt: skip


@pytest.mark.parametrize("latency_s", [0.1, 0.25])
def test_a_known_latency_is_found(latency_s):
    smooth, imu, fixes, _ = _record(latency_s)
    V = imu_velocity(smooth.nav.t, smooth.nav.q_nb, imu.dv_b, smooth.accel_bias)
    tau, info = estimate_latency(smooth.nav.t, V, fixes)
    assert info["significant"]
    assert tau == pytest.approx(latency_s, abs=0.005)


@pytest.mark.parametrize("manoeuvre", [True, False])
def test_no_latency_or_no_manoeuvre_moves_nothing(manoeuvre):
    smooth, imu, fixes, _ = _record(0.0 if manoeuvre else 0.2, manoeuvre=manoeuvre, seed=3)
    V = imu_velocity(smooth.nav.t, smooth.nav.q_nb, imu.dv_b, smooth.accel_bias)
    tau, info = estimate_latency(smooth.nav.t, V, fixes)
    assert tau == 0.0 and not info["significant"]
    calls = []
    out, moved, info = correct_latency(("f", smooth), fixes, lambda f: calls.append(f), imu)
    assert out == ("f", smooth) and moved is fixes and not info["applied"] and not calls


def test_correct_latency_moves_the_fixes_and_reruns():
    smooth, imu, fixes, _ = _record(0.18, seed=5)
    runs = []

    def again(f):  # a pass on the moved fixes (the solution here does not depend on them)
        runs.append(np.asarray(f.t))
        return "forward", smooth

    out, moved, info = correct_latency(("first", smooth), fixes, again, imu)
    assert info["applied"] and info["latency_s"] == pytest.approx(0.18, abs=0.005)
    assert out == ("forward", smooth) and len(runs) >= 1
    np.testing.assert_allclose(np.asarray(moved.t), np.asarray(fixes.t) - info["latency_s"])
    np.testing.assert_allclose(runs[-1], np.asarray(moved.t))


def test_a_stated_latency_is_used_as_it_is():
    smooth, imu, fixes, _ = _record(0.18, seed=6)
    runs = []

    def again(f):
        runs.append(np.asarray(f.t))
        return "forward", smooth

    out, moved, info = correct_latency(("first", smooth), fixes, again, imu, stated=0.0)
    assert out == ("first", smooth) and moved is fixes and not runs  # 0: the stamps as they are
    assert info == {"latency_s": 0.0, "applied": False, "source": "stated"}
    out, moved, info = correct_latency(("first", smooth), fixes, again, imu, stated=0.11)
    assert out == ("forward", smooth) and len(runs) == 1 and info["applied"]
    np.testing.assert_allclose(runs[0], np.asarray(fixes.t) - 0.11)  # no estimate: 0.11 kept


def test_cli_rejects_a_bad_latency(tmp_path, capsys):
    from pdpas_jax.app import main

    for bad in ("-0.1", "abc", "5"):
        with pytest.raises(SystemExit) as e:
            main(["process", str(tmp_path), "--out", str(tmp_path / "o"), "--gps-latency", bad])
        assert e.value.code == 2
        assert "--gps-latency" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
