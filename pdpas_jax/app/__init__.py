"""pdpas_jax.app: the application on top of the library and the calibration toolkit.

Processing methods (the paper's chain and the best method), campaigns and Monte Carlo studies,
the real-time estimator, error analysis, reports and the ``pdpas`` command line. This layer may
import ``pdpas_jax``'s lower layers and ``calibration``; nothing below imports it.

Every name is imported on first use (module ``__getattr__``): ``pdpas process`` does not pay
for the campaign, Monte Carlo, real-time or calibration machinery (and what they import:
Matplotlib for campaign reports, the simulator) at start-up.
"""

import importlib

#: public name -> (module of this package, its name there)
_NAMES: dict[str, tuple[str, str]] = {
    "best_inputs": ("_best", "best_inputs"),
    "run_best": ("_best", "run_best"),
    "enable_compilation_cache": ("_cache", "enable_compilation_cache"),
    "calibrate_unit": ("_calibrate", "calibrate_unit"),
    "CampaignResult": ("_campaign", "CampaignResult"),
    "process_campaign": ("_campaign", "process_campaign"),
    "request_cpu_devices": ("_campaign", "request_cpu_devices"),
    "write_minimal_outputs": ("_campaign", "write_minimal_outputs"),
    "main": ("_cli", "main"),
    "console_main": ("_cli", "console_main"),
    "Target": ("_coords", "Target"),
    "add_projected_columns": ("_coords", "add_projected_columns"),
    "resolve_target": ("_coords", "resolve_target"),
    "utm_crs": ("_coords", "utm_crs"),
    "warm_figures": ("_figures", "warm_figures"),
    "figure_workers": ("_figure_workers", "figure_workers"),
    "impact_point": ("_impact", "impact_point"),
    "impact_statistics": ("_impact", "impact_statistics"),
    "InitialConditions": ("_initial", "InitialConditions"),
    "write_kml": ("_kml", "write_kml"),
    "run_paper": ("_paper", "run_paper"),
    "parachute_performance": ("_performance", "parachute_performance"),
    "ProcessResult": ("_pipeline", "ProcessResult"),
    "finish_drop": ("_pipeline", "finish_drop"),
    "process_drop": ("_pipeline", "process_drop"),
    "write_outputs": ("_pipeline", "write_outputs"),
    "Prepared": ("_prepare", "Prepared"),
    "prepare_drop": ("_prepare", "prepare_drop"),
    "RealtimeEstimator": ("_realtime", "RealtimeEstimator"),
    "RealtimeOutput": ("_realtime", "RealtimeOutput"),
    "chunks_by_time": ("_realtime", "chunks_by_time"),
    "realtime_compilations": ("_realtime", "compilations"),
    "recorded_programs": ("_executables", "recorded_programs"),
    "replay": ("_realtime", "replay"),
    "replay_inputs": ("_realtime", "replay_inputs"),
    "replay_errors": ("_realtime", "errors_against_truth"),
    "refit_drop": ("_refit", "refit_drop"),
    "StepLog": ("_steps", "StepLog"),
    "UnitCalibration": ("_unit", "UnitCalibration"),
    "apply_calibration": ("_unit", "apply_calibration"),
    "load_unit": ("_unit", "load_unit"),
    "unit_corrections": ("_unit", "unit_corrections"),
    "unit_toml": ("_unit", "unit_toml"),
    "write_unit": ("_unit", "write_unit"),
}

__all__ = sorted(_NAMES)


def __getattr__(name: str):
    if name in _NAMES:
        module, attr = _NAMES[name]
        value = getattr(importlib.import_module(f"{__name__}.{module}"), attr)
        globals()[name] = value  # later look-ups skip this function
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_NAMES))
