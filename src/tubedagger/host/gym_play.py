"""`tubedagger play MODULE:CALLABLE --env ENV_ID`: a host policy on a Gymnasium env, as `experiments.play`
plays a checkpoint on a Brax env.

`host.collect.collect_recordings` rolls the policy out (no noise; reset seeds from numpy's generator of
`seed`). Gymnasium does not say which early ends are failures, so an episode that ended before the env's
TimeLimit counts as ended early.
"""

from __future__ import annotations

from tubedagger.experiments.play import PlayResult, check_counts


def play_gym(env, expert, *, episodes: int = 10, seed: int = 0) -> PlayResult:
    """Roll a host expert callable out on a Gymnasium env (`host.collect.collect_recordings`, no noise)."""
    from tubedagger.host.collect import collect_recordings
    from tubedagger.host.spaces import env_id_of, max_episode_steps

    check_counts(episodes, seed)
    rec = collect_recordings(env, expert, episodes=int(episodes), seed=int(seed))
    lengths = rec.alive.sum(axis=1).astype(int)
    limit = max_episode_steps(env)
    return PlayResult(env=env_id_of(env), returns=rec.rewards.sum(axis=1), lengths=lengths,
                      failures=lengths < (limit if limit is not None else rec.obs.shape[1]), obs=rec.obs,
                      failure_words="ended before the TimeLimit")


__all__ = ["play_gym"]
