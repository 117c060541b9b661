"""Experiments: sweep configs and presets, the resumable results store, sweeps (local or Ray), reports, the demo."""

from tubedagger.experiments.config import PRESETS, SweepConfig, TubeSettings, load_sweep_config, sweep_from_dict
from tubedagger.experiments.report import summary_table, write_report
from tubedagger.experiments.store import ResultsStore, StoreError
from tubedagger.experiments.sweep import Cell, load_results, plan, run_sweep

__all__ = ["PRESETS", "Cell", "ResultsStore", "StoreError", "SweepConfig", "TubeSettings", "load_results",
           "load_sweep_config", "plan", "run_sweep", "summary_table", "sweep_from_dict", "write_report"]
