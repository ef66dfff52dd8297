"""The joint fit: initial conditions, bias splines, scale factors and mounting offsets.

Simulated drops (``pdpas_jax._sim``): the GPS-covered descent of a full CDS mission at 100 Hz,
from 10 s after GPS reacquisition (when the receiver's noise has settled to ~1.3x nominal),
30 s long. Thresholds:

* whiteness: with the paper preset's drifting bias (Gauss-Markov 180 deg/h, tau = 7 s; thermal
  drift), the spline fit (knots every 2 s, smoothness from the drop.toml bias instability and
  white noise) leaves velocity residuals whose RMS per axis is within 20 % of the realised GPS
  noise (the RMS of GPS minus the true antenna velocity over the same fixes) and whose lag-1
  autocorrelation is below ``3 / sqrt(M)`` (M fixes: the 3-sigma band of a white sequence); a
  constant-bias fit of the same data fails one of the two. The preset's scale factors and
  misalignments are taken as calibrated (they are not the drifting bias under test).
* offsets: each lever-arm axis within 3 of its reported sigma of the simulator's truth.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import calibration as cal
import pdpas_jax as pj
from calibration import _error_model, _joint
from pdpas_jax._sim import simulate_drop
from pdpas_jax._sim._trajectory import point_states

CFG = cal.JointConfig(method="sequential")


def _descent_window(preset, seed=3, start_after_s=10.0, length_s=30.0):
    sim = simulate_drop("cds", preset, seed=seed, duration="full", rate_hz=100.0)
    drop, truth = sim.drop, sim.truth
    t0 = truth["t_gps_reacquired"] + start_after_s
    t1 = t0 + length_s
    imu = cal.imu_from_drop(drop, t0, t1)
    e = truth["sensor"].errors
    calibrated = pj.SensorErrors.zeros()._replace(
        gyro_scale=jnp.asarray(e.gyro_scale),
        accel_scale=jnp.asarray(e.accel_scale),
        gyro_misalign=jnp.asarray(e.gyro_misalign),
        accel_misalign=jnp.asarray(e.accel_misalign),
    )
    imu = pj.correct_imu(imu, calibrated)
    fixes = cal.fixes_from_drop(drop, float(imu.t[0]), float(imu.t[-1]))
    lat, lon, h, v, q = point_states(sim.pose, imu.t[:1], jnp.zeros(3))
    s0 = pj.NavState(imu.t[0], q[0], v[0], lat[0], lon[0], h[0])
    # A warm start as from an Euler IC fit: 0.3 deg, 0.1 m/s off.
    rpy = pj.rpy_from_quat(s0.q_nb) + jnp.deg2rad(jnp.array([0.3, -0.3, 0.3]))
    guess = s0._replace(q_nb=pj.quat_from_rpy(rpy), v_n=s0.v_n + 0.1)
    lever = jnp.asarray(truth["lever_arm_m"])
    w = np.asarray(fixes.weight) > 0
    _, _, _, v_ant, _ = point_states(sim.pose, fixes.t, lever)
    noise = np.sqrt(np.mean((np.asarray(fixes.v_n - v_ant)[w]) ** 2, 0))
    return sim, imu, fixes, guess, noise


def _priors(drop, **kw):
    return cal.PriorSpec.from_settings(
        drop.settings,
        rpy_sigma_deg=(1.0, 1.0, 2.0),
        v_sigma_m_s=(0.5, 0.5, 0.5),
        lever_arm_sigma_m=(0.1, 0.1, 0.1),
        **kw,
    )


def test_error_model_matches_the_exact_jacobian():
    """The curvature model against ``jacfwd`` through the mechanization, block by block
    (scale factors and misalignments included)."""
    sim, imu, fixes, guess, _ = _descent_window("tactical", length_s=8.0)
    prob = cal.joint_problem(
        guess, imu, fixes, origin=cal.origin_of(sim.drop), knot_spacing_s=2.0,
        priors=_priors(sim.drop),
    )  # fmt: skip
    cfg = CFG._replace(fit_scale=True, fit_misalignment=True)
    cols = _joint.columns(cfg, prob.coef0.shape[0])
    x = _joint.pack(_joint.JointParams(
        prob.priors.rpy, prob.priors.v_n, prob.priors.anchor, prob.priors.lever_arm_b,
        jnp.zeros(3), prob.coef0[:, :3], prob.coef0[:, 3:], jnp.zeros(3), jnp.zeros(3),
    ), cols)  # fmt: skip

    def data(y):
        return _joint._forward(y, prob, cols, cfg)[0]

    def model(y):
        _, _, aux = _joint._forward(y, prob, cols, cfg)
        p = _joint.unpack(y, prob, cols)
        return _error_model.model_jacobian(
            aux.traj, aux.imu_c, aux.pred, prob.fixes, p.rpy, p.lever_arm_b, prob.anchor.A,
            prob.knot_t0, prob.knot_spacing, cols, cfg.chunk, cfg.use_position,
        )  # fmt: skip

    J = np.asarray(jax.jit(jax.jacfwd(data))(x))
    Jm = np.asarray(jax.jit(model)(x))
    K = cols.n_coef
    blocks = {
        "rpy": (cols.rpy, 3), "v": (cols.v_n, 3), "anchor": (cols.anchor, 3),
        "lever": (cols.lever_arm, 3), "position_bias": (cols.position_bias, 3),
        "gyro": (cols.gyro_coef, 3 * K), "accel": (cols.accel_coef, 3 * K),
        "gyro_scale": (cols.gyro_scale, 3), "accel_scale": (cols.accel_scale, 3),
        "gyro_misalign": (cols.gyro_misalign, 6), "accel_misalign": (cols.accel_misalign, 6),
    }  # fmt: skip
    for name, (c, n) in blocks.items():
        a, b = J[:, c : c + n], Jm[:, c : c + n]
        rel = np.linalg.norm(a - b) / np.linalg.norm(a)
        assert rel < 0.03, (name, rel)


def test_spline_fit_whitens_the_paper_preset_and_recovers_the_lever_arm():
    sim, imu, fixes, guess, noise = _descent_window("paper")
    drop, truth = sim.drop, sim.truth
    origin = cal.origin_of(drop)
    m = int(np.sum(np.asarray(fixes.weight)))
    spline = cal.fit_joint(
        cal.joint_problem(
            guess, imu, fixes, origin=origin, knot_spacing_s=2.0, priors=_priors(drop)
        ),
        CFG,
    )
    assert bool(spline.converged)
    ratio = np.asarray(spline.rms_velocity) / noise
    lag1 = np.abs(np.asarray(spline.lag1_velocity))
    assert np.all((0.8 < ratio) & (ratio < 1.2)), ratio
    assert np.all(lag1 < 3.0 / np.sqrt(m)), lag1
    # The lever arm: from the canopy's swing (velocity) and attitude (position).
    lever = np.asarray(truth["lever_arm_m"])
    err = np.abs(np.asarray(spline.params.lever_arm_b) - lever)
    sigma = np.asarray(spline.sigma.lever_arm_b)
    assert np.all(err < 3.0 * sigma), (err, sigma)
    assert np.all(sigma < 0.1)  # the data improve on the 0.1 m prior
    # A constant bias (smoothness prior a thousand times tighter) cannot follow the drift.
    constant = cal.fit_joint(
        cal.joint_problem(
            guess, imu, fixes, origin=origin, knot_spacing_s=2.0,
            priors=_priors(drop, gyro_bias_instability_deg_h=1e-3, accel_bias_instability_mg=1e-5,
                           gyro_arw_deg_rt_h=None, accel_vrw_m_s_rt_h=None),
        ),
        CFG,
    )  # fmt: skip
    ratio_c = np.asarray(constant.rms_velocity) / noise
    lag1_c = np.abs(np.asarray(constant.lag1_velocity))
    assert np.any(ratio_c > 1.2) or np.any(lag1_c > 3.0 / np.sqrt(m)), (ratio_c, lag1_c)


@pytest.mark.slow
def test_exact_gradient_polish_moves_the_fit_by_a_small_fraction_of_sigma():
    """The curvature model sets only the steps: polishing with the exact gradient (reverse mode
    through the mechanization) moves no parameter by more than 0.1 sigma."""
    sim, imu, fixes, guess, _ = _descent_window("tactical", length_s=15.0)
    prob = cal.joint_problem(
        guess, imu, fixes, origin=cal.origin_of(sim.drop), knot_spacing_s=3.0,
        priors=_priors(sim.drop),
    )  # fmt: skip
    base = cal.fit_joint(prob, CFG)
    polished = cal.fit_joint(prob, CFG._replace(polish_iterations=3))
    cols = _joint.columns(CFG, prob.coef0.shape[0])
    shift = np.abs(np.asarray(_joint.pack(polished.params, cols) - _joint.pack(base.params, cols)))
    assert np.all(shift < 0.1 * np.asarray(base.uncertainty.sigma))


def test_level_time_ties_only_the_first_coefficient_with_the_walk_since_the_level():
    """``PriorSpec.level_time_s``: one tie of the spline's first coefficient, its sigma the
    level's grown by the splines' random walk (steps without the white term) over the time
    from the level to the start; without it every coefficient is tied at the level's sigma."""
    t = 100.0 + 0.01 * np.arange(4001)  # 40 s at 100 Hz: K = 10 knots at 5 s
    imu = pj.Imu(jnp.asarray(t), jnp.zeros((t.size, 3)), jnp.zeros((t.size, 3)))
    init = pj.NavState(jnp.asarray(t[0]), jnp.array([1.0, 0.0, 0.0, 0.0]), jnp.zeros(3),
                       jnp.asarray(0.6), jnp.asarray(0.2), jnp.asarray(500.0))  # fmt: skip
    fixes = pj.GpsFixes(t=jnp.asarray(t[::100]), lat_rad=jnp.full(41, 0.6),
                        lon_rad=jnp.full(41, 0.2), h_m=jnp.full(41, 500.0),
                        v_n=jnp.zeros((41, 3)), pos_sigma_m=jnp.ones(41),
                        vel_sigma_m_s=jnp.full(41, 0.05))  # fmt: skip
    kw = dict(gyro_bias_instability_deg_h=20.0, accel_bias_instability_mg=0.3,
              gyro_level_sigma=(1e-4,) * 3, accel_level_sigma=(3e-3,) * 3)  # fmt: skip
    origin = np.array([0.6, 0.2, 500.0])
    every = cal.joint_problem(init, imu, fixes, origin=origin, knot_spacing_s=5.0,
                              priors=cal.PriorSpec(**kw)).priors  # fmt: skip
    K = every.gyro_level_sigma.shape[0]
    assert K > 4 and np.allclose(every.gyro_level_sigma, 1e-4)
    once = cal.joint_problem(init, imu, fixes, origin=origin, knot_spacing_s=5.0,
                             priors=cal.PriorSpec(**kw, level_time_s=40.0)).priors  # fmt: skip
    g = np.asarray(once.gyro_level_sigma)
    assert np.all(np.isinf(g[1:])) and np.all(np.isinf(np.asarray(once.accel_level_sigma)[1:]))
    walk = 20.0 * np.pi / 180 / 3600  # rad/s per 5 s step (instability, no correlation time)
    np.testing.assert_allclose(g[0], np.sqrt(1e-4**2 + walk**2 * 60.0 / 5.0), rtol=1e-12)
    a = np.asarray(once.accel_level_sigma)[0]
    np.testing.assert_allclose(a, np.sqrt(3e-3**2 + (0.3e-3 * 9.80665) ** 2 * 12.0), rtol=1e-12)
