"""A person as the host driver's expert, at a web page: `tubedagger host-run ENV OUT --expert browser`.

Modules: `config` (`TeleopConfig`, the command's --teleop-* options; no jax), `session`
(`TeleopSession`: the person's live input and the latest frame, shared by the loop and the server; every
message checked), `pacer` (`Pacer`: the loop's `host.rollout.StepObserver`, holding the control rate in
wall time, pausing while the person is away, measuring their seconds), `expert` (`browser_expert`: the
expert callable that reads the latest input), `server` (`TeleopServer`: the page, its frames and its
input over HTTP, token-checked), `person` (`SimulatedPerson`: a person with reaction delay, noise and
take-over latency, driving the same session headless), `frames` (`mujoco_frames`: a MuJoCo env
drawn by MuJoCo's offscreen renderer for the page), `run` (`run_teleop`: the command's machinery),
`page.html` (the page). See docs/teleop.md.
"""
