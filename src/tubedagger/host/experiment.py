"""Host runs into a results store: algorithms × seeds on one Gymnasium env and expert, resumable.

    spec = HostRunSpec(env_id="InvertedPendulum-v5", expert="tubedagger.host.experts:lqr_inverted_pendulum",
                       algorithms=("tube", "lazy", "distance"), seeds=(0, 1), tube="pendulum-tube.npz")
    store = run_host_experiment(spec, "runs/pendulum")      # then: tubedagger report runs/pendulum

Each (algorithm, seed) is one cell of the run folder's results store
(`experiments.store`, the layout sweeps write, so `tubedagger report` reads
it): one row per iteration with the same columns as a sweep's cells. A cell
id is a hash of everything that determines the run (env id and kwargs, the
expert: its 'module:callable' name, or an 'sb3:' model's file hashes, the
loop config, σ, the algorithm, its options and resolved parameters, the
seed, the tube's and the demonstrations' file hashes, the number of vector
envs, and the state function for a tube over the state).

While a cell runs, its progress is saved to RUN_DIR/host/<cell_id>.progress.npz
after every chunk of episodes (`host.progress_file`); an expert that raises
stops the run with an `ExpertError`, the cells already finished stay in the
store, the unfinished cell's collected episodes and iterations stay in its
progress file, and running the same spec again resumes from them.

Each finished cell's aggregated dataset goes to RUN_DIR/datasets/<cell_id>.npz
(`experiments.datasets`), its labels in the loop's [-1, 1] units with the
env's action box beside them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd

from tubedagger.experiments.spec import ExperimentSpec
from tubedagger.experiments.store import ResultsStore
from tubedagger.experiments.cells import Cell, cell_rows, plan_cells, store_cell
from tubedagger.host.teleop.config import BROWSER
from tubedagger.loop.config import DEFAULT_SIGMA, LoopConfig

HOST_FOLDER = "host"
"""RUN_DIR/host/: the progress files of unfinished host cells."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class HostRunSpec(ExperimentSpec):
    """What a host experiment runs (see the module docstring): the fields an `ExperimentSpec` shares with a
    sweep (name, seeds, algorithms, params, options, novice), then the host run's own."""

    env_id: str
    """A Gymnasium id ('InvertedPendulum-v5'; 'module:Id' imports the module that registers it first)."""
    expert: str
    """The expert as 'module:callable' (see `host.callable_expert`) or 'sb3:PATH.zip' (`host.sb3_expert`)."""
    loop: LoopConfig = LoopConfig()
    sigma: float = DEFAULT_SIGMA
    """σ, the noise on executed expert actions, in the loop's [-1, 1] action units."""
    tube: str | None = None
    """Tube file (e.g. from `tubedagger host-tube`) for the algorithms that need one."""
    demos: str | None = None
    """Recorded trajectories (npz, `tube.recorded` layout) that seed the dataset instead of expert episodes."""
    vector_envs: int = 1
    """> 1: run episodes N at a time in a `gymnasium.vector.SyncVectorEnv`."""
    env_kwargs: dict = dataclasses.field(default_factory=dict)
    """Keyword arguments of `gymnasium.make`."""
    name: str = "host"
    """The run's name in reports (the store's `sweep` column)."""
    terminated_is_failure: bool = True
    state_fn: str | None = None
    """The env's physical state as 'module:callable' (`host.state`), for a tube over the state; None: none."""
    vecnormalize: str | None = None
    """An 'sb3:' expert's VecNormalize pickle (its observation statistics); None: none."""

    def __post_init__(self):
        from tubedagger.loop import LoopParams, get_algorithm

        super().__post_init__()  # name, seeds, algorithms, the params and options tables, novice
        for name in self.algorithms:
            entry = get_algorithm(name)
            if entry.needs_tube and self.tube is None:
                raise ValueError(f"algorithm {name!r} needs a tube; pass --tube TUBE.npz (a file from `tubedagger host-tube`)")
        if not (isinstance(self.vector_envs, int) and self.vector_envs >= 1):
            raise ValueError(f"vector_envs = {self.vector_envs!r}; allowed: an int >= 1")
        if not (np.isfinite(self.sigma) and self.sigma >= 0):
            raise ValueError(f"sigma = {self.sigma!r}; allowed: a finite number >= 0")
        self._build_run_params(LoopParams(sigma=self.sigma))
        if self.state_fn is not None and not isinstance(self.state_fn, str):
            raise ValueError(f"state_fn = {self.state_fn!r}; allowed: 'module:callable' or None")


def file_sha256(path: str | None) -> str | None:
    """The sha256 of a file's bytes (a cell id's part); a Minari dataset id ("minari:ID") stands for itself."""
    from tubedagger.tube.recorded import MINARI_PREFIX

    if path is not None and str(path).startswith(MINARI_PREFIX):
        return str(path)
    return _bytes_sha256(path)


def _bytes_sha256(path: str | None) -> str | None:
    if path is None:
        return None
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def expert_identity(spec: HostRunSpec) -> str | dict:
    """The expert's part of a cell id: its 'module:callable' name, or for an 'sb3:' model the sha256 of its
    zip and of its VecNormalize pickle (None without one), so that a changed model is a new cell. Refuses a
    missing model file, and --vecnormalize with another expert (`host.sb3_expert.sb3_paths`)."""
    from tubedagger.host.sb3_expert import sb3_paths

    paths = sb3_paths(spec.expert, spec.vecnormalize)
    if paths is None:
        return spec.expert
    return {"sb3": _bytes_sha256(paths[0]), "vecnormalize": _bytes_sha256(paths[1])}


def make_host_env(spec: HostRunSpec):
    """The spec's env: `gymnasium.make`, or a SyncVectorEnv of `vector_envs` copies."""
    from tubedagger.host.spaces import make_gym_env

    first = make_gym_env(spec.env_id, **spec.env_kwargs)  # one clear error for an unknown id
    if spec.vector_envs == 1:
        return first
    import gymnasium

    fns = [lambda: first] + [lambda: make_gym_env(spec.env_id, **spec.env_kwargs)] * (spec.vector_envs - 1)
    return gymnasium.vector.SyncVectorEnv(fns)


def plan(spec: HostRunSpec) -> list[Cell]:
    """Every cell of the spec (algorithm-major, then seed)."""
    hashes = {"tube": file_sha256(spec.tube), "demos": file_sha256(spec.demos)}
    expert = expert_identity(spec)

    def shared_key(algorithm, entry, run_params, variant) -> dict:
        key = {"host": 1, "env_id": spec.env_id, "env_kwargs": spec.env_kwargs, "expert": expert,
               "loop": dataclasses.asdict(entry.loop_config(spec.loop)), "loop_params": run_params.loop.to_dict(),
               "algorithm": algorithm, "options": spec.options.get(algorithm, {}),
               "tube": hashes["tube"] if entry.needs_tube else None, "demos": hashes["demos"],
               "vector_envs": spec.vector_envs, "terminated_is_failure": spec.terminated_is_failure}
        if variant == "state":  # only where it is called: other cells keep the ids they had before
            key["state_fn"] = spec.state_fn
        if spec.novice is not None:  # likewise: a run that keeps no novice keeps its earlier ids
            key["novice"] = spec.novice
        return key

    return plan_cells(spec, shared_key=shared_key, variants=lambda entry: (_variant(spec, entry),))


def _variant(spec: HostRunSpec, entry) -> str | None:
    """The tube's space ("obs", "obs+action", "state": the sweeps' tube variants), None without a tube."""
    if not entry.needs_tube:
        return None
    from tubedagger.tube.io import load_tube
    from tubedagger.tube.tube import SPACE_OF

    tube, meta = load_tube(spec.tube)
    if tube.coordinates in SPACE_OF:
        return SPACE_OF[tube.coordinates]
    return "obs+action" if meta.get("with_action") else "obs"


def rows(spec: HostRunSpec, cell: Cell, metrics: dict, seconds: float, *,
         tube_calls: float | None = None) -> pd.DataFrame:
    """The cell's rows: one per iteration, the columns of a sweep's cells (`experiments.cells.cell_rows`).

    `tube_calls`: the expert calls of the cell's tube (its metadata's `expert_calls`), as `tube/expert_calls`.
    """
    constants = {} if tube_calls is None else {"tube/expert_calls": float(tube_calls)}
    return cell_rows(cell, metrics, experiment=spec.name, env=spec.env_id, seconds=seconds,
                     record={"host": spec_dict(spec)}, constants=constants)


def spec_dict(spec: HostRunSpec) -> dict:
    out = dataclasses.asdict(spec)
    out["loop"] = dataclasses.asdict(spec.loop)
    # Absent when unused: a run folder written before they existed resumes.
    for key in ("state_fn", "novice", "vecnormalize"):
        if out[key] is None:
            del out[key]
    return out


def load_demos(path: str, env):
    """The recorded trajectories at `path` as driver demos (checked against the env's sizes)."""
    from tubedagger.host.driver import Demos
    from tubedagger.host.spaces import env_sizes
    from tubedagger.tube.recorded import read_recordings

    obs_size, box = env_sizes(env)
    rec = read_recordings(path)
    if rec.obs.shape[-1] != obs_size or rec.actions is None or rec.actions.shape[-1] != box.size:
        actions = None if rec.actions is None else rec.actions.shape
        raise ValueError(f"demos {path}: obs {rec.obs.shape} and actions {actions} do not fit the env's "
                         f"observation size {obs_size} and action size {box.size}; expected (N, T, {obs_size}) and "
                         f"(N, T, {box.size})")
    return Demos(obs=rec.obs, actions=rec.actions, alive=rec.alive, rewards=rec.rewards)


def _novice_checkpoint(spec: HostRunSpec, cell: Cell, kept: dict):
    """The kept novice in the expert checkpoint format, its env the Gymnasium id."""
    from tubedagger.loop.novice import novice_expert

    return novice_expert(kept["params"], kept["obs_mean"], kept["obs_std"], metadata={
        "env": spec.env_id, "driver": "host", "cell_id": cell.cell_id,
        "source": f"host run {spec.name}, cell {cell.label} ({spec.novice} novice)"})


SPEC_FILE = "host.json"
"""RUN_DIR/host.json: the spec of the host run that owns the folder (a rerun must give the same one)."""


def _check_spec_file(run_dir: Path, spec: HostRunSpec, *, write: bool = False) -> None:
    """Refuse a folder that holds a sweep or another host run's spec; write the spec when missing (`write`)."""
    import json

    from tubedagger.io_utils import atomic_output

    if (run_dir / "config.json").is_file():
        raise ValueError(f"{run_dir} is a sweep's run folder (it has config.json); give host-run a folder of its own")
    path = run_dir / SPEC_FILE
    saved = json.loads(json.dumps(spec_dict(spec), default=str))
    if path.is_file():
        try:
            found = json.loads(path.read_text())
        except (OSError, ValueError) as error:
            raise ValueError(f"cannot read {path}: {error}; restore it, or use a new folder") from None
        if found != saved:
            changed = sorted(k for k in set(found) | set(saved) if found.get(k) != saved.get(k))
            raise ValueError(f"{run_dir} holds another host run ({', '.join(changed)} differ); rerun with the same "
                             "settings to resume, or use a new folder")
    elif write:
        with atomic_output(path, overwrite=False) as tmp:
            Path(tmp).write_text(json.dumps(saved, indent=2, sort_keys=True))


def run_host_experiment(spec: HostRunSpec, run_dir: str | Path, *, parents: bool = False,
                        progress_fn: Callable[[str, dict], None] | None = None,
                        expert: Any = None, observer: Any = None) -> ResultsStore:
    """Run every cell of `spec` that RUN_DIR's store lacks; return the store.

    `progress_fn(event, info)`: ("cell", {label, cell_id}) before a cell, ("iteration", {label, iteration,
    metrics}) after each of its iterations, ("stored", {label}) after it. `expert` overrides loading
    `spec.expert` (an already built callable or an `expert_factory`, e.g. in tests, or the teleop page's
    person). `observer` (a `host.rollout.StepObserver`, the teleop page's `Pacer`) watches and paces every
    cell's episodes and gets the same events. Raises `ExpertError` when the expert fails:
    finished cells are stored, the running cell's progress is kept and resumed by the next call.
    """
    from tubedagger.experiments.datasets import dataset_record
    from tubedagger.host.driver import HostDriver, check_inputs
    from tubedagger.host.callable_expert import load_expert_callable
    from tubedagger.host.state import load_state_fn
    from tubedagger.loop import get_algorithm

    # Everything that can be refused is checked before the run folder is made: the input files, the env id,
    # the expert's import, the output location, and every algorithm's gate against the env, the tube and
    # the demos (`check_inputs`).
    from tubedagger.tube.recorded import MINARI_PREFIX

    for name, path in (("--tube", spec.tube), ("--demos", spec.demos)):
        if path is not None and not str(path).startswith(MINARI_PREFIX) and not Path(path).is_file():
            raise ValueError(f"{name} {path}: no such file")
    cells = plan(spec)
    run_dir = Path(run_dir)
    ResultsStore.check_new(run_dir, parents=parents)
    env = make_host_env(spec)
    if expert is None and spec.expert == BROWSER:
        raise ValueError("expert 'browser' is a person at the teleop page: run `tubedagger host-run ... --expert "
                         "browser` (or tubedagger.host.teleop.run.run_teleop), which serves the page")
    fn = (load_expert_callable(expert, env) if expert is not None
          else load_expert_callable(spec.expert, env, vecnormalize=spec.vecnormalize))
    if spec.state_fn is not None:
        load_state_fn(spec.state_fn)  # an import error stops here, even where no gate calls the function
    tube, tube_meta = None, {}
    if spec.tube is not None and any(get_algorithm(a).needs_tube for a in spec.algorithms):
        from tubedagger.tube.io import load_tube

        tube, tube_meta = load_tube(spec.tube)
    demos = load_demos(spec.demos, env) if spec.demos is not None else None
    gates = {}  # each algorithm's gate, built once: checked here, then run by each of its cells
    for algorithm in spec.algorithms:
        entry = get_algorithm(algorithm)
        gates[algorithm] = spec.gate(algorithm, tube)
        check_inputs(env, fn, gate=gates[algorithm], config=entry.loop_config(spec.loop), demos=demos,
                     state_fn=spec.state_fn)
    _check_spec_file(run_dir, spec)
    store = ResultsStore(run_dir, create=True, parents=parents)
    _check_spec_file(run_dir, spec, write=True)
    pending = [c for c in cells if not store.has(c.cell_id)]
    if not pending:
        return store
    for cell in pending:
        entry, gate = get_algorithm(cell.algorithm), gates[cell.algorithm]
        driver = HostDriver(env, fn, gate=gate, config=entry.loop_config(spec.loop), demos=demos,
                            terminated_is_failure=spec.terminated_is_failure, state_fn=spec.state_fn,
                            observer=observer)
        params = cell.run_params
        if observer is not None:
            observer.event("cell", {"label": cell.label, "cell_id": cell.cell_id, "params": cell.params})
        if progress_fn is not None:
            progress_fn("cell", {"label": cell.label, "cell_id": cell.cell_id})
        report = None
        if progress_fn is not None:
            report = lambda i, m, label=cell.label: progress_fn("iteration", {"label": label, "iteration": i,  # noqa: E731
                                                                               "metrics": m})
        progress_path = run_dir / HOST_FOLDER / f"{cell.cell_id}.progress.npz"
        start = time.perf_counter()
        keep = spec.novice if gate.members == 1 and gate.interactive else None
        metrics = driver.run(cell.seed, params, progress_path=progress_path, run_id=cell.cell_id, progress_fn=report,
                             keep_novice=keep)
        kept = metrics.pop("novice", None)
        dataset = dataset_record(metrics.pop("dataset"), action_low=driver.box.low, action_high=driver.box.high)
        tube_calls = tube_meta.get("expert_calls") if entry.needs_tube else None
        store_cell(run_dir, store, cell, rows(spec, cell, metrics, time.perf_counter() - start, tube_calls=tube_calls),
                   novice=None if kept is None else _novice_checkpoint(spec, cell, kept), dataset=dataset)
        progress_path.unlink(missing_ok=True)  # the cell is in the store now
        if observer is not None:
            observer.event("stored", {"label": cell.label})
        if progress_fn is not None:
            progress_fn("stored", {"label": cell.label})
    return store
