"""The scripted expert (tracking zeta, then grasp / release / handle phases) reaches the
subtask's success conditions on fixed seeds, with the default region maps and spawn sets
(built on first use in outputs/, as the envs do), so the success conditions are reachable."""

from __future__ import annotations

import pytest

CASES = [
    ("Navigate", {}, 0),
    ("Pick", {"task": "tidy_house"}, 1),
    ("Place", {"target": 1}, 0),  # seed 1: the released apple rolls off its goal late in the episode
    ("Open", {}, 1),
    ("Place", {"task": "tidy_house"}, 1),
    ("Close", {}, 0),
    ("Open", {"target": 1}, 0),
    ("Pick", {"target": 1}, 0),
    ("Close", {"target": 1}, 1),
    ("Open", {"target": 1}, 5),
    ("Pick", {}, 0),  # the bowl by its rim, from the open drawer
    ("Place", {}, 0),  # the bowl, held by its rim, onto the table
]


@pytest.mark.parametrize(
    "name,kw,seed", CASES, ids=[f"{n}-{k.get('task', 'set_table')}-{k.get('target', 0)}-seed{s}" for n, k, s in CASES]
)
def test_expert_succeeds_on_a_fixed_seed(name, kw, seed):
    import sims.envs  # noqa: F401
    from mpahrl.robot.sapien_fetch import make_maniskill_env
    from sims.envs.scripted_expert import run_expert

    env = make_maniskill_env(
        f"mpahrl/{name}Subtask-v0",
        obs_mode="state",
        sim_backend="cpu",
        render_backend="none",
        reward_mode="normalized_dense",
        **kw,
    )
    try:
        r = run_expert(env, seed)
    finally:
        env.close()
    assert r["success_once"], r
    assert not r["fail"]


def test_random_actions_do_not_succeed_where_the_expert_does():
    import sims.envs  # noqa: F401
    from mpahrl.robot.sapien_fetch import make_maniskill_env

    env = make_maniskill_env(
        "mpahrl/PickSubtask-v0",
        task="tidy_house",
        obs_mode="state",
        sim_backend="cpu",
        render_backend="none",
        reward_mode="normalized_dense",
    )
    try:
        env.reset(seed=1)
        env.action_space.seed(1)
        hits = 0
        for _ in range(200):
            _, _, _, _, info = env.step(env.action_space.sample())
            hits += int(info["success"][0])
        assert hits == 0
    finally:
        env.close()
