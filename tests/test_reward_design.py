"""Success pays more than loitering: in the training configuration (the env defaults: continuous
manipulation, episodic Navigate with the absorbing success value, R_MP on), the scripted
expert's discounted return beats a do-nothing and a random episode's by a clear margin, for
every subtask (on main before the rules rewrite, doing nothing out-earned succeeding on
Navigate 33 to 18 and on Pick 28.8 to 26.6)."""

from __future__ import annotations

import pytest
import torch

GAMMA = 0.99
MARGIN = 1.5
CASES = [("Navigate", {"init": "challenging"}, 0), ("Pick", {"task": "tidy_house"}, 1), ("Place", {"target": 1}, 1),
         ("Open", {}, 1), ("Close", {}, 0)]


def _episode(env, seed, policy):
    from mpahrl.robot.fetch_spec import load_fetch_spec
    from sims.envs.scripted_expert import ScriptedExpert

    env.reset(seed=seed)
    env.action_space.seed(seed)
    expert = None
    if policy == "expert":
        expert = ScriptedExpert(load_fetch_spec())
        expert.reset(env)
    ret, disc, success = 0.0, 1.0, False
    while True:
        if policy == "zero":
            a = torch.zeros(13)
        elif policy == "random":
            a = torch.as_tensor(env.action_space.sample())
        else:
            a = expert.act(env)
        _, r, term, trunc, info = env.step(a)
        ret += disc * float(r[0])
        disc *= GAMMA
        success |= bool(info["success"][0])
        if bool(term[0]) or bool(trunc[0]):
            return ret, success


@pytest.mark.parametrize("name,kw,seed", CASES, ids=[c[0] for c in CASES])
def test_the_experts_return_beats_loitering_and_random(name, kw, seed):
    import sims.envs  # noqa: F401
    from mpahrl.robot.sapien_fetch import make_maniskill_env

    env = make_maniskill_env(f"mpahrl/{name}Subtask-v0", obs_mode="state", sim_backend="cpu", render_backend="none",
                             reward_mode="normalized_dense", rules={"discount": GAMMA}, **kw)
    try:
        g_expert, ok = _episode(env, seed, "expert")
        g_zero, _ = _episode(env, seed, "zero")
        g_random, _ = _episode(env, seed, "random")
    finally:
        env.close()
    assert ok, "the expert succeeds on this seed"
    assert g_expert >= MARGIN * max(g_zero, g_random), (g_expert, g_zero, g_random)
