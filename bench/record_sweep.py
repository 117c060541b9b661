"""Run a sweep file as a user types it, and record what it printed: the stored result the docs render from.

Usage:  python bench/record_sweep.py CONFIG --record FILE [--cache] [--python-path DIR]

One fresh process, `tubedagger sweep CONFIG RUN_DIR` in a temporary folder (the run folder is deleted
afterwards), with an empty compilation cache unless `--cache` (then the user's own). `--python-path DIR` puts
DIR first on PYTHONPATH (e.g. a folder holding an optional package installed with `pip --target`). Written
to FILE (JSON, through a temporary file): `tubedagger.provenance` (this command, the revision, the
machine: CPU model, ISA flags, XLA flags, library versions), the sweep file's text, the wall seconds of
the process, the load average of this machine before and after (what else ran beside it), the run's
summary table (`experiments.report.summary_table`: header and rows as the command printed them), each run's
final numbers (`RUN_COLUMNS`), and, for a
sweep with `[tube] construction = "auto"`, the rule's choice and every candidate's diagnostics.
`bench/render.py` renders a record's table into a docs page; `tests/test_readme.py` checks the page.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def record_sweep(config: Path, *, cache: bool, python_path: str | None) -> dict:
    """Run the sweep once in a fresh folder; return the record (see the module docstring)."""
    from tubedagger.experiments.report import summary_table
    from tubedagger.provenance import provenance

    with tempfile.TemporaryDirectory(prefix="record-sweep-") as tmp:
        env = dict(os.environ)
        if not cache:
            env["TUBEDAGGER_COMPILATION_CACHE"] = str(Path(tmp) / "cache")
        if python_path:
            env["PYTHONPATH"] = os.pathsep.join(filter(None, [python_path, env.get("PYTHONPATH")]))
        run_dir = Path(tmp) / "run"
        load_before = os.getloadavg()
        begin = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "tubedagger.cli", "sweep", str(config), str(run_dir)],
                              env=env, capture_output=True, text=True)
        seconds = time.perf_counter() - begin
        if done.returncode != 0:
            raise SystemExit(f"the sweep exited {done.returncode}:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
        header, rows = summary_table(run_dir)
        auto = auto_record(run_dir)
        return {**({"auto": auto} if auto else {}), "runs": run_rows(run_dir), "provenance": provenance(),
                "config": str(config), "config_text": config.read_text(),
                "seconds": round(seconds, 1), "cache": "the user's" if cache else "empty",
                "load_average": {"before": [round(x, 2) for x in load_before],
                                 "after": [round(x, 2) for x in os.getloadavg()]},
                "summary": {"header": list(header), "rows": [list(map(str, row)) for row in rows]}}


RUN_COLUMNS = ("algorithm", "variant", "entry", "seed", "beta_minus", "beta_plus", "best_eval_reward", "run/solved",
               "run/switches_until_solved", "run/expert_actions_until_solved")
"""What the record keeps of each run (its final row, at every threshold setting): what the results pages
render from (BENCHMARKS "Who wins where")."""


def run_rows(run_dir: Path) -> list[dict]:
    """Each run's final numbers (`RUN_COLUMNS`), NaN as None."""
    import math

    from tubedagger.experiments.report import final_rows
    from tubedagger.experiments.store import ResultsStore

    runs = final_rows(ResultsStore(run_dir).read()).reset_index()
    out = []
    for row in runs[[c for c in RUN_COLUMNS if c in runs]].to_dict("records"):
        out.append({k: (None if isinstance(v, float) and math.isnan(v) else v.item() if hasattr(v, "item") else v)
                    for k, v in row.items()})
    return out


def auto_record(run_dir: Path) -> dict | None:
    """The choice of a sweep with `[tube] construction = "auto"` (RUN_DIR/tubes/auto.npz): the chosen candidate,
    why, every candidate's diagnostics and what they cost the expert; None for any other sweep."""
    from tubedagger.tube.io import load_tube

    path = run_dir / "tubes" / "auto.npz"
    if not path.is_file():
        return None
    meta = load_tube(path)[1]
    return {key: meta[key] for key in ("candidate", "auto_reason", "auto_table", "auto_thresholds", "auto_scale",
                                       "expert_calls_parts", "claim")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("config", type=Path)
    parser.add_argument("--record", type=Path, required=True)
    parser.add_argument("--cache", action="store_true", help="use the user's compilation cache (default: empty)")
    parser.add_argument("--python-path", default=None)
    args = parser.parse_args()
    from tubedagger.io_utils import atomic_output

    record = record_sweep(args.config, cache=args.cache, python_path=args.python_path)
    with atomic_output(args.record) as tmp:
        Path(tmp).write_text(json.dumps(record, indent=1) + "\n")
    print(f"{args.record}: {record['seconds']} s; " + "; ".join(" ".join(row[:2]) for row in record["summary"]["rows"]))


if __name__ == "__main__":
    main()
