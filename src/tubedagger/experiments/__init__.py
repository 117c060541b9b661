"""Experiments: sweep configs and presets, the resumable results store, sweeps (local or Ray), reports, the demo.

Names are imported on first use, so that `import tubedagger.experiments.expert_tube` (the CLI's tube
commands) does not pay for pandas, the sweep and the report.
"""

import importlib

_NAMES = {
    "PRESETS": "config", "SweepConfig": "config", "TubeSettings": "config", "load_sweep_config": "config",
    "sweep_from_dict": "config", "summary_table": "report", "write_report": "report", "ResultsStore": "store",
    "StoreError": "store", "Cell": "sweep", "load_results": "sweep", "plan": "sweep", "run_sweep": "sweep",
}


def __getattr__(name: str):
    if name in _NAMES:
        return getattr(importlib.import_module(f"tubedagger.experiments.{_NAMES[name]}"), name)
    raise AttributeError(f"module 'tubedagger.experiments' has no attribute {name!r}")


__all__ = sorted(_NAMES)
