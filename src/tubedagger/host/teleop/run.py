"""`host-run --expert browser`: Algorithm 1 with a person at the teleop page as the expert.

    store = run_teleop(spec, "runs/teleop", TeleopConfig(teleop_rate=20.0), announce=print)

The machinery of every host run (`host.experiment.run_host_experiment`: the
cells, the results store, the progress files, the report), with three
pieces added: a `TeleopSession` (the person's live input), a `TeleopServer`
that serves the page, and a `Pacer`, the driver's step observer (the control
rate in wall time, pauses, the person's seconds). With
`TeleopConfig.teleop_simulate` a `SimulatedPerson` drives the session
instead of a browser (the page can still be opened to watch).

A person who stops the run from the page (or closes the command) leaves the
finished cells in the store and the running cell's progress in its
progress file: the same command resumes, and nothing answered in a finished
episode is asked again.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

from tubedagger.host.teleop.config import BROWSER, TeleopConfig
from tubedagger.host.teleop.expert import browser_expert
from tubedagger.host.teleop.pacer import Pacer
from tubedagger.host.teleop.person import SimulatedPerson
from tubedagger.host.teleop.server import TeleopServer
from tubedagger.host.teleop.session import TeleopSession


LINGER_SECONDS = 2.0
"""How long the server stays up after the run, until an open page has been sent the last frame."""


@dataclasses.dataclass
class TeleopRun:
    """The pieces of one teleop run (`start_teleop`), for callers that watch it (tests, notebooks)."""

    session: TeleopSession
    pacer: Pacer
    server: TeleopServer | None
    person: SimulatedPerson | None = None


def scene_of(env) -> dict | None:
    """The scene the page draws for the host env `env`: a registered compiled env's picture (`EnvSpec.picture`,
    its `scene_data`, as registered: nav2d's arena), None for any other env (the page then draws the first two
    observations as a plane)."""
    name = getattr(getattr(env, "unwrapped", env), "registry_name", None)
    if name is None:
        return None
    from tubedagger.envs.registry import env_picture

    picture = env_picture(name)
    return None if picture is None else picture.scene_data()


def start_teleop(config: TeleopConfig, *, serve: bool = True) -> TeleopRun:
    """A session, its pacer, its server (started, unless `serve` is False) and its simulated person (built once
    the env is known, by the expert factory `expert_of`)."""
    session = TeleopSession()
    # A simulated person is never away (it posts on every frame, and there are none while the novice trains).
    absent = float("inf") if config.teleop_simulate is not None else config.teleop_absent
    pacer = Pacer(session, rate=config.teleop_rate, absent=absent)
    server = TeleopServer(session, host=config.teleop_host, port=config.teleop_port).start() if serve else None
    return TeleopRun(session=session, pacer=pacer, server=server)


def expert_of(run: TeleopRun, config: TeleopConfig, *, announce: Callable[[str], None] = print):
    """The expert factory of the run's person: the page's input, and the simulated person attached to it; the
    env's scene goes to the page (`scene_of`) before the run's first frame, and a MuJoCo env's frames
    (`host.teleop.frames`) to the pacer, or `announce` gets the one line saying why there are none."""
    from tubedagger.host.callable_expert import load_expert_callable
    from tubedagger.host.teleop.frames import FramesUnavailable, mujoco_frames

    def attach(env, box) -> None:
        run.session.scene = scene_of(env)
        if run.server is None:  # no page to show frames to
            return _attach_person(env)
        try:
            frames = mujoco_frames(env)
        except FramesUnavailable as error:
            frames, run.pacer.note = None, str(error)
            announce(f"tubedagger: warning: {error}")
        run.pacer.render = None if frames is None else frames.jpeg
        _attach_person(env)

    def _attach_person(env) -> None:
        if config.teleop_simulate is None or run.person is not None:
            return
        import numpy as np

        from tubedagger.host.spaces import env_sizes

        policy = load_expert_callable(config.teleop_simulate, env)
        policy(np.zeros(env_sizes(env)[0], np.float32))  # a jitted policy compiles now, not in a paced step
        run.person = SimulatedPerson(policy, rate=config.teleop_rate, delay=config.teleop_delay,
                                     noise=config.teleop_noise, latency=config.teleop_latency).attach(run.session)

    return browser_expert(run.session, attach=attach)


def run_teleop(spec, run_dir: str | Path, config: TeleopConfig, *, parents: bool = False,
               progress_fn: Callable[[str, dict], None] | None = None,
               announce: Callable[[str], None] = print, serve: bool = True, opened: Callable[[TeleopRun], None] | None = None):
    """Run `spec` (a `HostRunSpec` whose expert is 'browser') with the person at the page; returns the store.

    `announce(line)` gets the page's URL once it is served; `opened(run)` (if given) is called with the run's
    pieces before the loop starts (a test attaches its scripted page there). `serve` False serves no page
    (a simulated person only). Raises ValueError for a spec a person cannot drive (a vector env).
    """
    from tubedagger.host.experiment import run_host_experiment
    from tubedagger.host.teleop.frames import use_offscreen_gl

    use_offscreen_gl()  # effective where mujoco is not imported yet (the command line: `host_run` calls it first)
    if spec.expert != BROWSER:
        raise ValueError(f"run_teleop runs expert {BROWSER!r}, not {spec.expert!r}")
    if spec.vector_envs != 1:
        raise ValueError(f"--vector-envs {spec.vector_envs} with --expert browser; allowed: 1 (a person drives one "
                         "env)")
    if config.teleop_simulate is None and not serve:
        raise ValueError("a teleop run without a page needs a simulated person (--teleop-simulate MODULE:CALLABLE)")
    run = start_teleop(config, serve=serve)
    try:
        if run.server is not None:
            announce(f"teleop page: {run.server.url}")
            if config.teleop_open:
                import webbrowser

                webbrowser.open(run.server.url)
        if opened is not None:
            opened(run)
        store = run_host_experiment(spec, run_dir, parents=parents, progress_fn=progress_fn,
                                    expert=expert_of(run, config, announce=announce), observer=run.pacer)
        run.pacer.info.update(status="done")
        run.session.publish(run.pacer.frame())
        return store
    except BaseException as error:
        run.pacer.info.update(status="stopped", reason=str(error).splitlines()[0] if str(error) else repr(error))
        run.session.publish(run.pacer.frame())
        raise
    finally:
        if run.server is not None:
            if run.session.delivered > 0:  # a page has polled: let it show how the run ended
                run.session.wait_delivered(LINGER_SECONDS)
            run.server.stop()
