"""Success pays more than loitering: in the training configuration (the env defaults: continuous
manipulation, episodic Navigate with the absorbing success value, R_MP on), the scripted
expert's discounted return beats a do-nothing and a random episode's by a clear margin, for
every subtask (on main before the rules rewrite, doing nothing out-earned succeeding on
Navigate 33 to 18 and on Pick 28.8 to 26.6)."""

from __future__ import annotations

import pytest

GAMMA = 0.99
MARGIN = 1.5
CASES = [
    ("Navigate", {"init": "challenging"}, 0),
    ("Pick", {"task": "tidy_house"}, 1),
    ("Place", {"target": 1}, 1),
    ("Open", {}, 1),
    ("Close", {}, 0),
]


@pytest.mark.parametrize("name,kw,seed", CASES, ids=[c[0] for c in CASES])
def test_the_experts_return_beats_loitering_and_random(name, kw, seed):
    import sims.envs  # noqa: F401
    from mpahrl.robot.fetch_spec import load_fetch_spec
    from mpahrl.robot.sapien_fetch import make_maniskill_env
    from sims.policies.expert import ScriptedExpert
    from sims.policies import RandomPolicy, ZeroPolicy, run_episode

    env = make_maniskill_env(
        f"mpahrl/{name}Subtask-v0",
        obs_mode="state",
        sim_backend="cpu",
        render_backend="none",
        reward_mode="normalized_dense",
        rules={"discount": GAMMA},
        **kw,
    )
    try:
        expert = run_episode(env, ScriptedExpert(load_fetch_spec()), seed, GAMMA)
        zero = run_episode(env, ZeroPolicy(), seed, GAMMA)
        rand = run_episode(env, RandomPolicy(), seed, GAMMA)
    finally:
        env.close()
    assert expert.success_once, "the expert succeeds on this seed"
    g = (expert.discounted_return, zero.discounted_return, rand.discounted_return)
    assert g[0] >= MARGIN * max(g[1], g[2]), g
