"""Physical names of an env's coordinates, for the axes of tube figures: 'cart position', not 'dim 0'.

The observation's names are the env's own facts (`EnvSpec.obs_names`, or its picture's); the physical
state's (q, qd) are read off the MuJoCo model of any MuJoCo-based env: each joint's name for its position
entries, the same with a prime for its velocity entries (a free or ball joint's entries are numbered).
"""

from __future__ import annotations


def coordinate_names(env_name: str | None, space: str, dim: int) -> list[str] | None:
    """Names of a tube's `dim` coordinates over `space` ("obs", "obs+action" or "state") of env `env_name`;
    None when the env does not name them (an unknown env, or one without names for that space)."""
    from tubedagger.envs.registry import ENV_SPECS, env_picture

    spec = ENV_SPECS.get(env_name) if isinstance(env_name, str) else None
    if spec is None:
        return None
    if space == "state":
        names = state_names(env_name)
    else:
        picture = env_picture(env_name)
        names = list(spec.obs_names or (picture.obs_names if picture is not None else ()))
        if space == "obs+action" and names:
            names += [f"action {i}" for i in range(spec.action_size)]
    return names[:dim] if names and len(names) >= dim else None


def state_names(env_name: str) -> list[str]:
    """Names of the physical state (q, qd) of a MuJoCo-based env: [] for an env without a MuJoCo model."""
    from tubedagger.envs.registry import make_env

    env = make_env(env_name)
    while not hasattr(env, "sys") and hasattr(env, "env"):  # through the wrappers to the pipeline env
        env = env.env
    model = getattr(getattr(env, "sys", None), "mj_model", None) or getattr(env, "mj_model", None)
    if model is None:
        return []
    positions, velocities = [""] * model.nq, [""] * model.nv
    for j in range(model.njnt):
        name, kind = model.joint(j).name or f"joint {j}", int(model.jnt_type[j])
        n_q, n_v = {0: (7, 6), 1: (4, 3)}.get(kind, (1, 1))  # free, ball; slide and hinge have one each
        q0, v0 = int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])
        for k in range(n_q):
            positions[q0 + k] = name if n_q == 1 else f"{name} q{k}"
        for k in range(n_v):
            velocities[v0 + k] = f"{name}'" if n_v == 1 else f"{name}' {k}"
    return positions + velocities
