"""pdpas_jax.app: the application on top of the library and the calibration toolkit.

Processing methods (the paper's chain and the best method), campaigns and Monte Carlo studies,
the real-time estimator, error analysis, reports and the ``pdpas`` command line. This layer may
import ``pdpas_jax``'s lower layers and ``calibration``; nothing below imports it.
"""

from ._best import best_inputs as best_inputs
from ._best import run_best as run_best
from ._cache import enable_compilation_cache as enable_compilation_cache
from ._calibrate import calibrate_unit as calibrate_unit
from ._campaign import CampaignResult as CampaignResult
from ._campaign import process_campaign as process_campaign
from ._campaign import request_cpu_devices as request_cpu_devices
from ._cli import main as main
from ._coords import Target as Target
from ._coords import add_projected_columns as add_projected_columns
from ._coords import resolve_target as resolve_target
from ._coords import utm_crs as utm_crs
from ._impact import impact_point as impact_point
from ._impact import impact_statistics as impact_statistics
from ._initial import InitialConditions as InitialConditions
from ._kml import write_kml as write_kml
from ._paper import run_paper as run_paper
from ._performance import parachute_performance as parachute_performance
from ._pipeline import ProcessResult as ProcessResult
from ._pipeline import finish_drop as finish_drop
from ._pipeline import process_drop as process_drop
from ._pipeline import write_outputs as write_outputs
from ._prepare import Prepared as Prepared
from ._prepare import prepare_drop as prepare_drop
from ._realtime import RealtimeEstimator as RealtimeEstimator
from ._realtime import RealtimeOutput as RealtimeOutput
from ._realtime import chunks_by_time as chunks_by_time
from ._realtime import compilations as realtime_compilations  # noqa: F401 (public alias)
from ._realtime import replay as replay
from ._realtime import replay_inputs as replay_inputs
from ._refit import refit_drop as refit_drop
from ._steps import StepLog as StepLog
from ._unit import UnitCalibration as UnitCalibration
from ._unit import apply_calibration as apply_calibration
from ._unit import load_unit as load_unit
from ._unit import unit_corrections as unit_corrections
from ._unit import unit_toml as unit_toml
from ._unit import write_unit as write_unit
