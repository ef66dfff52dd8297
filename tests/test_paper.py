"""The paper method's mechanization of padded records: the padding never changes the output."""

import jax.numpy as jnp
import numpy as np

import pdpas_jax as pj
from pdpas_jax._core import analytic as _analytic
from pdpas_jax._core.imu import SensorErrors
from pdpas_jax.app._paper import mechanize
from pdpas_jax.app._records import SHAPE_BUCKET, pad_imu, trim


def test_tail_padded_to_the_record_length_is_the_bucketed_run():
    # run_paper pads the tail after the last window to the forward INS's length (one program
    # for both): a forward run is causal, so the samples after the end change nothing before.
    pose = _analytic.dynamic(shock_time_s=5.0)
    t = jnp.arange(3001) / 200.0
    imu = pj.imu_from_pose(pose, t)
    start = jax_first(pj.states_from_pose(pose, t[:1]))
    errors = SensorErrors.zeros()._replace(gyro_bias=jnp.array([1e-4, -2e-4, 5e-5]))
    bucketed, n = pad_imu(imu)
    longer, n2 = pad_imu(imu, length=3 * SHAPE_BUCKET)
    assert n == n2 == 3001
    assert bucketed.t.shape[0] == SHAPE_BUCKET and longer.t.shape[0] == 3 * SHAPE_BUCKET
    a = trim(mechanize(start, bucketed, errors), n)
    b = trim(mechanize(start, longer, errors), n)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    # and the run moved: the test would see a padding that leaked into the record
    assert float(np.abs(a.v_n[-1] - a.v_n[0]).max()) > 1.0


def jax_first(traj):
    return type(traj)(*(x[0] for x in traj))
