"""pdpas-jax: differentiable reconstruction of parachute-drop payload trajectories.

The Payload Derived Position Acquisition System (PDPAS, Tiaden and Yakimenko, AIAA GNC 2008)
rebuilt as a JAX estimator: strapdown INS mechanization, GPS blending, and exact-gradient
calibration of initial conditions, bias models and lever arms.

Conventions (stated once, used everywhere)
------------------------------------------
Frames
    ``b``  body: the IMU's sensing axes, FRD (x forward, y right, z down).
    ``n``  navigation: local-level NED (north, east, down) at the vehicle's position.
    ``e``  Earth: WGS84 ECEF.  ``i``: inertial.
    ``t``  the fixed local tangent plane (NED axes) at the drop's ``[origin]``; its ``n, e, d``
           coordinates are metres.
Names carry frames: ``v_n`` is a vector resolved in frame n; ``C_nb`` projects from b to n
(``v_n = C_nb @ v_b``); ``q_nb`` is the same rotation as a quaternion; ``omega_ib_b`` is the
angular rate of b with respect to i resolved in b; ``f_b`` is specific force in b.
Quaternions
    Scalar first ``[w, x, y, z]``, Hamilton product, ``q_nb`` rotates body vectors into NED:
    ``v_n = q_nb * v_b * conj(q_nb)``.
Euler angles
    Yaw-pitch-roll (3-2-1): ``C_nb = Rz(yaw) @ Ry(pitch) @ Rx(roll)``. Arrays of Euler angles are
    ordered ``rpy = [roll, pitch, yaw]`` (the column order of the drop files), radians inside the
    library, degrees only in files and plots.
Position
    WGS84 geodetic latitude and longitude in radians (degrees in files), ellipsoidal height in
    metres, positive up; ``d`` (down) is positive below the origin.
Units and precision
    SI throughout (m, s, rad, m/s, m/s^2). Navigation runs in float64; the library never changes
    global JAX configuration: entry points (the CLI, the tests' ``conftest.py``) call
    ``jax.config.update("jax_enable_x64", True)``, and numerical entry points check their dtype.
IMU samples
    Increments: ``dtheta_b[k]`` (rad) and ``dv_b[k]`` (m/s) are the integrals of ``omega_ib_b``
    and ``f_b`` over ``(t[k-1], t[k]]``. Rates are converted to increments by the trapezoidal rule.
Time
    float64 seconds relative to a drop's internal epoch, so that GPS seconds of week lose nothing.
"""

import importlib
import re
from typing import TYPE_CHECKING

from ._version import __version__ as __version__

# The public names below are imported on first use (module ``__getattr__``, the table made
# from these lines by `_lazy_names`): ``import pdpas_jax`` costs milliseconds, not the ~0.9 s
# of JAX, pandas and the whole library, so that ``pdpas --help``, a usage error or ``pdpas
# validate`` answer at once and ``pdpas process`` forks its figure worker before them. Type
# checkers read the imports as written; so does the stored executables' source hash
# (``app._executables``), which follows every import line of a module.
if TYPE_CHECKING:
    from ._core.analytic import coning as pose_coning  # noqa: F401 (public alias)
    from ._core.analytic import dynamic as pose_dynamic  # noqa: F401 (public alias)
    from ._core.analytic import stationary as pose_stationary  # noqa: F401 (public alias)
    from ._core.compile import COMPILER_OPTIONS as COMPILER_OPTIONS
    from ._core.compile import run_program as run_program
    from ._core.compile import set_program_runner as set_program_runner
    from ._core.earth import GAMMA_EQUATOR as GAMMA_EQUATOR
    from ._core.earth import GAMMA_POLE as GAMMA_POLE
    from ._core.earth import OMEGA_IE as OMEGA_IE
    from ._core.earth import WGS84_A as WGS84_A
    from ._core.earth import WGS84_B as WGS84_B
    from ._core.earth import WGS84_E2 as WGS84_E2
    from ._core.earth import WGS84_F as WGS84_F
    from ._core.earth import WGS84_GM as WGS84_GM
    from ._core.earth import dcm_en as dcm_en
    from ._core.earth import earth_rate_n as earth_rate_n
    from ._core.earth import ecef_to_geodetic as ecef_to_geodetic
    from ._core.earth import geodetic_to_ecef as geodetic_to_ecef
    from ._core.earth import geodetic_to_ned as geodetic_to_ned
    from ._core.earth import gravity_n as gravity_n
    from ._core.earth import ned_to_geodetic as ned_to_geodetic
    from ._core.earth import radii as radii
    from ._core.earth import transport_rate_n as transport_rate_n
    from ._core.errors import DropError as DropError
    from ._core.errors import DropWarning as DropWarning
    from ._core.imu import SensorErrors as SensorErrors
    from ._core.imu import apply_sensor_errors as apply_sensor_errors
    from ._core.imu import correct_imu as correct_imu
    from ._core.imu import imu_from_rates as imu_from_rates
    from ._core.kinematics import imu_from_pose as imu_from_pose
    from ._core.kinematics import states_from_pose as states_from_pose
    from ._core.mechanize import mechanize as mechanize
    from ._core.mechanize import strapdown as strapdown
    from ._core.mechanize import validate_inputs as validate_inputs
    from ._core.rotation import dcm_from_quat as dcm_from_quat
    from ._core.rotation import dcm_from_rotvec as dcm_from_rotvec
    from ._core.rotation import dcm_from_rpy as dcm_from_rpy
    from ._core.rotation import quat_conjugate as quat_conjugate
    from ._core.rotation import quat_from_dcm as quat_from_dcm
    from ._core.rotation import quat_from_rotvec as quat_from_rotvec
    from ._core.rotation import quat_from_rpy as quat_from_rpy
    from ._core.rotation import quat_multiply as quat_multiply
    from ._core.rotation import quat_normalize as quat_normalize
    from ._core.rotation import quat_rotate as quat_rotate
    from ._core.rotation import rotvec_from_dcm as rotvec_from_dcm
    from ._core.rotation import rotvec_from_quat as rotvec_from_quat
    from ._core.rotation import rpy_from_dcm as rpy_from_dcm
    from ._core.rotation import rpy_from_quat as rpy_from_quat
    from ._core.rotation import skew as skew
    from ._core.state import Imu as Imu
    from ._core.state import NavState as NavState
    from ._data.drop import Drop as Drop
    from ._data.drop import DropSettings as DropSettings
    from ._data.drop import Origin as Origin
    from ._data.fixes import DEFAULT_POS_SIGMA_M as DEFAULT_POS_SIGMA_M
    from ._data.fixes import DEFAULT_VEL_SIGMA_M_S as DEFAULT_VEL_SIGMA_M_S
    from ._data.fixes import fixes_from_drop as fixes_from_drop
    from ._data.fixes import imu_from_drop as imu_from_drop
    from ._data.fixes import origin_of as origin_of
    from ._data.gaps import bridge_gaps as bridge_gaps
    from ._data.importers import import_kf_gins as import_kf_gins
    from ._data.importers import import_navego as import_navego
    from ._data.importers import import_pyins as import_pyins
    from ._data.importers import parse_outage as parse_outage
    from ._data.importers import withhold_gps as withhold_gps
    from ._data.importers import write_imported as write_imported
    from ._data.io import load_drop as load_drop
    from ._data.io import write_drop as write_drop
    from ._data.io import write_solution as write_solution
    from ._estimation.alignment import Alignment as Alignment
    from ._estimation.alignment import coarse_align as coarse_align
    from ._estimation.ekf import FilterResult as FilterResult
    from ._estimation.ekf import ekf_filter as ekf_filter
    from ._estimation.ekf import validate_filter_inputs as validate_filter_inputs
    from ._estimation.error_dynamics import ERROR_STATE as ERROR_STATE
    from ._estimation.gps import AntennaPrediction as AntennaPrediction
    from ._estimation.gps import GpsFixes as GpsFixes
    from ._estimation.gps import TangentFixes as TangentFixes
    from ._estimation.gps import antenna_offset_n as antenna_offset_n
    from ._estimation.gps import antenna_rows as antenna_rows
    from ._estimation.gps import antenna_velocity_n as antenna_velocity_n
    from ._estimation.gps import body_rate_eb as body_rate_eb
    from ._estimation.gps import fixes_from_ned as fixes_from_ned
    from ._estimation.gps import pad_fixes as pad_fixes
    from ._estimation.gps import position_residuals as position_residuals
    from ._estimation.gps import predict_antenna as predict_antenna
    from ._estimation.gps import sigma3 as sigma3
    from ._estimation.gps import tangent_fixes as tangent_fixes
    from ._estimation.gps import velocity_residuals as velocity_residuals
    from ._estimation.multirate import mr_filter as mr_filter
    from ._estimation.multirate import mr_smooth as mr_smooth
    from ._estimation.noise import NoiseSpec as NoiseSpec
    from ._estimation.noise import SensorPrior as SensorPrior
    from ._estimation.noise import extended_initial_covariance as extended_initial_covariance
    from ._estimation.noise import initial_covariance as initial_covariance
    from ._estimation.noise_id import CONSUMER_MEMS_DEFAULT as CONSUMER_MEMS_DEFAULT
    from ._estimation.noise_id import NoiseModel as NoiseModel
    from ._estimation.noise_id import estimate_noise as estimate_noise
    from ._estimation.noise_id import find_motionless as find_motionless
    from ._estimation.noise_id import innovation_scale as innovation_scale
    from ._estimation.smoother import SmoothResult as SmoothResult
    from ._estimation.smoother import rts_smooth as rts_smooth
    from ._estimation.step import DEFAULT_GATE_PROBABILITY as DEFAULT_GATE_PROBABILITY
    from ._estimation.step import FilterOutput as FilterOutput
    from ._estimation.step import FilterParams as FilterParams
    from ._estimation.step import FilterState as FilterState
    from ._estimation.step import UpdateInfo as UpdateInfo
    from ._estimation.streaming import ImuChunk as ImuChunk
    from ._estimation.streaming import filter_init as filter_init
    from ._estimation.streaming import filter_step as filter_step
    from ._estimation.streaming import iter_chunks as iter_chunks
    from ._estimation.yaw_gsf import GsfNoise as GsfNoise
    from ._estimation.yaw_gsf import GsfResult as GsfResult
    from ._estimation.yaw_gsf import yaw_converged as yaw_converged
    from ._estimation.yaw_gsf import yaw_gsf as yaw_gsf


def _lazy_names() -> dict[str, tuple[str, str]]:
    """Public name -> (module, attribute), from the ``TYPE_CHECKING`` imports of this file."""
    with open(__file__, encoding="utf-8") as f:
        text = f.read()
    found = re.findall(r"^    from \.([\w.]+) import (\w+) as (\w+)\b", text, re.MULTILINE)
    return {alias: (module, attr) for module, attr, alias in found}


_LAZY = _lazy_names()

#: The simulator's public names, imported on first use: the simulator pulls in scipy.signal and
#: scipy.interpolate (over a second of every process's start) and only ``pdpas simulate``,
#: ``demo``, ``montecarlo`` and the studies use it.
_SIM_NAMES = frozenset(
    {"IMU_PRESETS", "BusModel", "GpsModel", "ImuSpec", "SimResult", "simulate_batch",
     "simulate_drop"}
)  # fmt: skip


def __getattr__(name: str):
    if name in _LAZY:
        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(f".{module}", __name__), attr)
    elif name in _SIM_NAMES:
        from . import _sim

        value = getattr(_sim, name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | _SIM_NAMES)
