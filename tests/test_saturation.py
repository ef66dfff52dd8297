"""Clipped IMU rows (``app/_saturation.py``): found at the full-scale range, their lost angle
as process noise, and the lost rotation put back from a smoothed attitude (issue 13)."""

import numpy as np
import pytest

from pdpas_jax._core.errors import DropError
from pdpas_jax.app._saturation import (
    clipping,
    clipping_process_noise,
    relinearised_increments,
    stated_ranges,
)

DT = 0.005
RANGE = np.deg2rad(450.0)  # rad/s


def _record(peak_deg_s: float, seed: int = 0):
    """4 s at 200 Hz: white gyro noise plus, on x, a 25 ms whip of ``peak_deg_s`` at 2 s
    (the line-stretch whip of personnel seed 3000), clipped at RANGE; the true and measured
    increments."""
    rng = np.random.default_rng(seed)
    t = np.arange(801) * DT
    rate = rng.normal(scale=np.deg2rad(0.05), size=(t.size, 3))
    rate[:, 0] += np.deg2rad(peak_deg_s) * np.exp(-0.5 * ((t - 2.0) / 0.008) ** 2)
    true = rate * DT
    measured = np.clip(true, -RANGE * DT, RANGE * DT)
    dv = np.tile([0.0, 0.0, -9.8 * DT], (t.size, 1)) + rng.normal(scale=1e-4, size=(t.size, 3))
    return t, true, measured, dv


def _rodrigues(phi):
    a = np.linalg.norm(phi)
    K = np.array([[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]])
    if a < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(a) / a * K + (1.0 - np.cos(a)) / a**2 * K @ K


def _dcms(dtheta):
    """(N, 3, 3) the attitude integrated from the increments (row k covers (t[k-1], t[k]])."""
    C, out = np.eye(3), [np.eye(3)]
    for d in dtheta[1:]:
        C = C @ _rodrigues(d)
        out.append(C)
    return np.asarray(out)


def _quat(C):
    """Scalar-first quaternion of a DCM away from a half turn (``C = I + 2 w [u x] + ...``)."""
    w = 0.5 * np.sqrt(1.0 + np.trace(C))
    return np.array([w, C[2, 1] - C[1, 2], C[0, 2] - C[2, 0], C[1, 0] - C[0, 1]]) / [
        1,
        4 * w,
        4 * w,
        4 * w,
    ]


def _attitude(dtheta):
    return np.asarray([_quat(C) for C in _dcms(dtheta)])


def test_clipped_rows_found_at_the_range_and_nowhere_else():
    t, true, measured, dv = _record(1430.0)
    c = clipping(t, measured, dv)
    assert c.any and c.gyro[:, 1:].sum() == 0 and not c.accel.any()
    clipped = np.abs(true[1:, 0]) > RANGE * DT
    assert np.array_equal(c.gyro[:, 0], clipped) and clipped.sum() >= 3
    assert abs(c.gyro_range[0] - RANGE) < 1e-9
    # an unclipped whip (its peak reached once) is no clip, nor is white noise
    t, true, measured, dv = _record(400.0)
    assert not clipping(t, measured, dv).any
    # one full scale per triad: a slow axis's quantised level hit twice is no range while
    # another axis reads more
    slow = measured.copy()
    slow[:, 2] = np.round(slow[:, 2] / (RANGE * DT / 2000)) * (RANGE * DT / 2000)
    slow[[100, 300, 500], 2] = np.abs(slow[:, 2]).max()
    assert not clipping(t, slow, dv).any
    # a stated range reads the same rows even where only one reaches it
    g, a = stated_ranges({"imu": {"gyro_range_deg_s": 450.0, "accel_range_g": 18.0}})
    assert abs(g - RANGE) < 1e-12 and abs(a - 18.0 * 9.80665) < 1e-12
    assert stated_ranges({"imu": {"gyro_range_deg_s": 450}}) == (RANGE, None)
    for bad in ("450", -1.0, 0, float("nan"), True):
        with pytest.raises(DropError, match=r"\[imu\] gyro_range_deg_s must be a positive"):
            stated_ranges({"imu": {"gyro_range_deg_s": bad}})
    t, true, measured, dv = _record(1430.0)
    assert np.array_equal(clipping(t, measured, dv, g, a).gyro, c.gyro)


def test_lost_angle_process_noise_is_the_clipped_increment_about_the_sensor_axis():
    t, true, measured, dv = _record(1430.0)
    c = clipping(t, measured, dv)
    # body x pointing east (yaw 90 deg): the lost roll is an attitude error about east
    C = _rodrigues(np.array([0.0, 0.0, np.pi / 2]))
    q = np.tile(_quat(C), (t.size, 1))
    x = clipping_process_noise(c, measured, dv, q, 27)
    att = x[:, 6:9].sum(axis=0)
    m = int(c.gyro[:, 0].sum())  # one run: its 1-sigma is its own clipped angle, m RANGE DT
    assert abs(np.sqrt(att[1]) - m * RANGE * DT) < 1e-9 * m * RANGE * DT
    assert att[0] < 1e-20 and att[2] < 1e-20 and not x[:, :6].any() and not x[:, 9:].any()


def test_lost_rotation_put_back_from_the_smoothed_attitude():
    """A smoother that knew the attitude on both sides of the clip (here: the truth's) gives the
    lost angle back: the corrected increments integrate to the true attitude after it, which
    the clipped ones miss by the lost angle (17 deg here)."""
    t, true, measured, dv = _record(1430.0)
    c = clipping(t, measured, dv)
    # a tumbling load: the body turns about y and z as well around the clip
    turn = np.deg2rad([0.0, 30.0, -20.0]) * DT
    true = true + turn
    measured = measured + turn
    q_true, q_meas = _attitude(true), _attitude(measured)
    lost = np.rad2deg(np.sum(true[:, 0] - measured[:, 0]))
    assert lost > 10.0
    dth, back = relinearised_increments(c, measured, q_meas, q_true, 20)
    assert len(back) == 1 and abs(back[0] - lost) < 0.02 * lost
    unclipped = np.concatenate([[True], ~c.gyro[:, 0]])
    assert np.array_equal(dth[unclipped], measured[unclipped])  # only clipped rows change
    miss = _dcms(measured)[-1].T @ _dcms(true)[-1]
    left = _dcms(dth)[-1].T @ _dcms(true)[-1]
    angle = lambda C: np.rad2deg(np.arccos(np.clip((np.trace(C) - 1.0) / 2.0, -1.0, 1.0)))  # noqa: E731
    assert angle(miss) > 10.0 and angle(left) < 0.05 * angle(miss)
