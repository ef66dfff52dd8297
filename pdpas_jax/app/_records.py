"""What the processing methods pass around: a method's `Solution`, a drop's `ProcessResult`,
a campaign's `CampaignResult`, and the record helpers every method shares (slicing, the shape
buckets that let drops of similar length share one compilation, trimming, table interpolation)."""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import numpy as np
import pandas as pd

from .._core.rotation import rpy_from_quat
from .._core.state import Imu, NavState
from .._data.drop import Drop
from .._estimation.events import Events
from . import _executables

DEG = np.pi / 180.0
PRE_ROLL_S = 1.0  # the INS starts this long before the stated first motion (video timing)


@dataclass
class Solution:
    """One method's solution on the IMU samples from first motion to the end of the data."""

    method: str
    nav: NavState  # (N,) trajectory
    sigma: dict[str, np.ndarray] | None  # sigma_* columns where the method gives them
    fitted: dict
    diagnostics: dict
    # The best method's smoothed sensor errors at every sample (host arrays): ``gyro_bias``
    # (N, 3) rad/s and ``accel_bias`` (N, 3) m/s^2, absolute; ``sensor`` (N, 12) the scale
    # factors and triad rotations beyond the stationary span's errors (see
    # :func:`pdpas_jax.app._refit.corrected_by_track`); None for the other methods.
    sensor_track: dict | None = None


def _interp_table(table: pd.DataFrame, t: float, columns: list[str]) -> np.ndarray:
    tt = table["t"].to_numpy()
    return np.array([np.interp(t, tt, table[c].to_numpy()) for c in columns])


def _interp_angle_deg(table: pd.DataFrame, t: float, column: str) -> float:
    tt = table["t"].to_numpy()
    a = np.unwrap(np.deg2rad(table[column].to_numpy()))
    return float(np.interp(t, tt, a))


def slice_imu(imu: Imu, t0: float, t1: float = np.inf) -> Imu:
    t = np.asarray(imu.t)
    sel = np.flatnonzero((t >= t0) & (t <= t1))
    # sliced on the host, then transferred: an eager slice of a device array compiles (or
    # loads) a small program per shape in every process
    return jax.tree.map(lambda x: jax.device_put(np.asarray(x)[sel[0] : sel[-1] + 1]), imu)


SHAPE_BUCKET = 4096  # IMU samples: processed records are padded to a multiple of this


# GPS fixes, likewise. Coarse on purpose: the filter's cost does not grow with padded fixes
# (they are placed on IMU steps once), while every new bucket is a compilation (~40 s CPU
# for the 27-state filter and smoother): a record reprocessed with a few fixes withheld or
# lost should reuse its compilation.
FIX_BUCKET = 256


def pad_imu(imu: Imu, multiple: int = SHAPE_BUCKET, length: int | None = None) -> tuple[Imu, int]:
    """Pad a record to a multiple of ``multiple`` samples so that drops of similar length share
    one compilation. The padding continues the clock at the nominal rate after the last sample
    with the last increments repeated; it carries no measurement, so neither the filter and
    smoother nor a forward INS estimate anything before it differently. Returns the padded
    record and the real length (trim outputs with ``[:n]``). ``length``: pad to exactly this
    many samples instead (a campaign's common length)."""
    n = int(imu.t.shape[0])
    pad = (-n) % multiple if length is None else length - n
    if pad == 0:
        return imu, n
    # In NumPy, then one transfer per field: jnp.concatenate on device arrays would compile
    # (or load) a small program per record length in every process.
    t = np.asarray(imu.t)
    dt = float(np.median(np.diff(t)))
    t_pad = t[-1] + dt * np.arange(1, pad + 1)

    # jax.device_put, not jnp.asarray: jnp.asarray of a NumPy array is a program of its own
    # (``stage``), compiled or loaded per shape in every process
    def rep(x):
        x = np.asarray(x)
        return jax.device_put(np.concatenate([x, np.broadcast_to(x[-1], (pad, *x.shape[1:]))]))

    return Imu(jax.device_put(np.concatenate([t, t_pad])), rep(imu.dtheta_b), rep(imu.dv_b)), n


# jitted (a stored executable of one (4,) shape) rather than ~12 eager operations per process
_rpy_from_quat_jit = jax.jit(rpy_from_quat)


def initial_rpy_deg(q_nb) -> np.ndarray:
    """(3,) deg: roll, pitch, yaw of one attitude quaternion (a solution's start), on the host."""
    q = np.asarray(q_nb, np.float64)
    return np.rad2deg(np.asarray(_executables.call("rpy_from_quat", _rpy_from_quat_jit, q)))


def trim(tree, n: int):
    """The first ``n`` samples of every leaf, as host (NumPy) arrays: slicing device arrays
    eagerly would compile a small program per shape in every process."""
    return jax.tree.map(lambda x: np.asarray(x)[:n], tree)


def _state_at(traj: NavState, k: int) -> NavState:
    return jax.tree.map(lambda x: x[k], traj)


@dataclass
class ProcessResult:
    drop: Drop
    events: Events
    solutions: dict[str, Solution]
    frames: dict[str, pd.DataFrame]  # contract trajectory tables (absolute time)
    errors: dict[str, dict]  # per method: error analysis against truth / KTM
    summary: dict


@dataclass
class CampaignResult:
    """Per-drop results of a campaign, in input order, and the drops that failed."""

    results: dict[str, ProcessResult]  # drop name -> result
    failures: dict[str, str]  # drop name or folder -> one-line reason
    timings: dict[str, float] = field(default_factory=dict)  # step -> seconds
    batches: list[dict] = field(default_factory=list)  # per compiled call: shape and seconds
