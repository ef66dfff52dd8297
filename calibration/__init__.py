"""calibration: exact-gradient fits of a PDPAS drop, on pdpas_jax's public API only.

The fits of the PDPAS paper (Tiaden and Yakimenko, AIAA GNC 2008, sections IV.C-IV.D), each a
single compiled computation (the whole Levenberg-Marquardt loop under ``jit``) that vmaps over
drops of the same shape:

* stationary calibration: :func:`stationary_calibration` (biases and levelled attitude from a
  motionless span, with what is and is not observable there);
* initial conditions from the aircraft: :func:`aircraft_initial_state` (1553 bus, rigging
  offset fitted from the clinometer by :func:`fit_rigging`, antenna-to-load-station offset);
* the Euler IC GPS correction: :func:`fit_euler_ic` (one window; Gauss-Newton covariance and a
  yaw-observability verdict), :func:`fit_euler_ic_batch`, and :func:`euler_ic_sweep` (refit
  every 5 s across the GPS-covered spans, forward runs, backward run to first motion);
* the joint fit: :func:`joint_problem` and :func:`fit_joint` (initial conditions, cubic
  B-spline biases on all six channels with a smoothness prior from the IMU specification,
  optional scale factors and misalignments, the GPS lever arm, the antenna-to-load-station
  offset, a GPS position offset), :func:`fit_joint_batch`;
* building blocks: :func:`levenberg_marquardt`, :func:`gauss_newton_uncertainty`, the spline basis.

Conventions are ``pdpas_jax``'s (FRD body, NED, scalar-first ``q_nb``, Euler 3-2-1 ``rpy``,
SI units, radians, float64; the caller enables x64).

The GPS measurement (fixes type, antenna model, drop-to-fixes builder) is ``pdpas_jax``'s one
layer; the names below are re-exported from it for the fits' users: ``GpsFixes``,
``fixes_from_drop``, ``make_fixes`` (:func:`pdpas_jax.fixes_from_ned`), ``imu_from_drop``,
``origin_of``, ``predict_antenna``.
"""

import pdpas_jax as pj
from pdpas_jax import GpsFixes as GpsFixes
from pdpas_jax import fixes_from_drop as fixes_from_drop
from pdpas_jax import imu_from_drop as imu_from_drop
from pdpas_jax import origin_of as origin_of
from pdpas_jax import predict_antenna as predict_antenna

from ._aircraft import AircraftData as AircraftData
from ._aircraft import AircraftIC as AircraftIC
from ._aircraft import RiggingFit as RiggingFit
from ._aircraft import aircraft_data as aircraft_data
from ._aircraft import aircraft_initial_state as aircraft_initial_state
from ._aircraft import fit_rigging as fit_rigging
from ._aircraft import load_state as load_state
from ._covariance import Uncertainty as Uncertainty
from ._covariance import gauss_newton_uncertainty as gauss_newton_uncertainty
from ._euler import EulerFit as EulerFit
from ._euler import EulerFitConfig as EulerFitConfig
from ._euler import EulerProblem as EulerProblem
from ._euler import euler_problem as euler_problem
from ._euler import fit_euler_ic as fit_euler_ic
from ._euler import fit_euler_ic_batch as fit_euler_ic_batch
from ._euler import solve_euler_ic as solve_euler_ic
from ._euler import stack_problems as stack_problems
from ._joint import OFF_DIAGONAL as OFF_DIAGONAL
from ._joint import JointConfig as JointConfig
from ._joint import JointFit as JointFit
from ._joint import JointParams as JointParams
from ._joint import JointPriors as JointPriors
from ._joint import JointProblem as JointProblem
from ._joint import PositionAnchor as PositionAnchor
from ._joint import PriorSpec as PriorSpec
from ._joint import fit_joint as fit_joint
from ._joint import fit_joint_batch as fit_joint_batch
from ._joint import joint_problem as joint_problem
from ._joint import misalign_matrix as misalign_matrix
from ._joint import solve_joint as solve_joint
from ._lbfgs import LbfgsConfig as LbfgsConfig
from ._lbfgs import fit_joint_lbfgs as fit_joint_lbfgs
from ._lm import LMConfig as LMConfig
from ._lm import LMResult as LMResult
from ._lm import levenberg_marquardt as levenberg_marquardt
from ._programs import run_program as run_program
from ._programs import set_program_runner as set_program_runner
from ._runin import LoadStation as LoadStation
from ._runin import RunInAntenna as RunInAntenna
from ._runin import fit_load_station as fit_load_station
from ._runin import runin_antenna as runin_antenna
from ._spline import SplineBasis as SplineBasis
from ._spline import knot_count as knot_count
from ._spline import spline_basis as spline_basis
from ._spline import step_sigma as step_sigma
from ._stationary import StationaryCalibration as StationaryCalibration
from ._stationary import level_angles as level_angles
from ._stationary import levelled_rpy as levelled_rpy
from ._stationary import stationary_calibration as stationary_calibration
from ._stationary import stationary_calibration_from_drop as stationary_calibration_from_drop
from ._sweep import EulerSweep as EulerSweep
from ._sweep import SweepProblem as SweepProblem
from ._sweep import euler_ic_sweep as euler_ic_sweep
from ._sweep import window_fixes as window_fixes
from ._synthetic import antenna_truth as antenna_truth
from ._synthetic import synthetic_fixes as synthetic_fixes
from ._unit import Combined as Combined
from ._unit import combine_runs as combine_runs

make_fixes = pj.fixes_from_ned  # the array builder, under its former calibration name
