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
    ("Close", {"target": 1}, 7),  # the door at 0.97 of its range (articulation level 3 of 4)
    ("Close", {"target": 1}, 11),  # level 1: the door swung shut faster than the base could follow
    ("Close", {"target": 1}, 3),  # the arm sets out on the drive's last 30 cm, else the 200 steps run out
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
    from sims.policies.expert import run_expert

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


def test_the_expert_drives_with_the_arm_zeta_was_planned_with():
    """An episode starts with MS-HAB's arm noise (up to 0.2 rad per joint); zeta's base stage
    was checked with the nominal arm. While the base drives, the expert brings the torso and
    arm to zeta's, so the arm it carries past a fridge door is the one planned clear of it."""
    import numpy as np

    import sims.envs  # noqa: F401
    from mpahrl.robot.fetch_spec import load_fetch_spec
    from mpahrl.robot.sapien_fetch import make_maniskill_env
    from sims.policies.expert import Phase, ScriptedExpert

    env = make_maniskill_env(
        "mpahrl/PickSubtask-v0", target=1, obs_mode="state", sim_backend="cpu", render_backend="none"
    )
    try:
        u = env.unwrapped
        tested = 0
        for seed in (0, 2, 3):  # the episodes whose base drives for 10 steps or more
            obs, _ = env.reset(seed=seed)
            ex = ScriptedExpert(load_fetch_spec())
            ex.reset(env)
            cols = ex.cols
            zeta_arm = u.reference_path(0).waypoints[0, cols]

            def arm_error() -> float:
                return float(np.max(np.abs(u.agent.robot.get_qpos()[0].numpy()[cols] - zeta_arm)))

            assert arm_error() > 0.05  # the noise the seed draws
            for _ in range(10):
                obs, *_ = env.step(ex.act(obs, env))
            if ex.phase is not Phase.BASE:
                continue  # a short base stage: nothing to test on this seed
            assert arm_error() < 0.03, seed
            tested += 1
        assert tested >= 2
    finally:
        env.close()


@pytest.mark.parametrize("kw,seed", [({}, 7), ({"target": 1}, 8)], ids=["drawer-seed7", "fridge-seed8"])
def test_the_first_handle_grasp_holds(kw, seed):
    """The first grasp of a handle holds the bar: across the drawer's horizontal bar at zeta's
    own azimuth (square to the front was out of reach: the servo drifted off the bar), across
    the fridge's vertical bar as square to the front as the arm reaches, and never more
    oblique than zeta's approach (at zeta's 33 degrees the open outer finger met the panel
    first and the fingers closed in front of the bar). Both seeds slipped twice before, with the
    ring spawns; from the front box (1fa2412) the fridge seed's zeta approaches at 31 degrees,
    square is out of reach, and the grasp at 27 degrees holds."""
    import math

    import numpy as np

    import sims.envs  # noqa: F401
    from mpahrl.robot.fetch_spec import load_fetch_spec
    from mpahrl.robot.sapien_fetch import make_maniskill_env
    from sims.policies.expert import Phase, ScriptedExpert
    from sims.policies.expert.handle import HANDLE_OBLIQUE_MAX

    env = make_maniskill_env(
        "mpahrl/OpenSubtask-v0",
        obs_mode="state",
        sim_backend="cpu",
        render_backend="none",
        reconfiguration_freq=1,
        **kw,
    )
    try:
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        u = env.unwrapped
        ex = ScriptedExpert(load_fetch_spec())
        ex.reset(env)
        fix = u.ctx.layout.fixture(u.art_name)
        n = fix.to_world(np.array([-1.0, 0.0, 0.0])) - fix.to_world(np.zeros(3))  # into the front

        def off_square(a):
            return math.acos(float(np.clip(n[:2] @ a[:2] / np.linalg.norm(a[:2]), -1, 1)))

        zeta_a = None
        for _ in range(150):
            if ex.phase is Phase.PRE and zeta_a is None:  # zeta's approach, from where the base stopped
                zeta_a = ex.view.base_pose()[:3, :3] @ ex.plan.approach_R[:, 0]
            obs, *_ = env.step(ex.act(obs, env))
            if ex.phase is Phase.PUSH and ex.st.count >= 5:
                break
        assert ex.phase is Phase.PUSH and ex.st.regrasps == 0 and bool(u.grasped()[0])
        if "target" in kw:  # the fridge: squared up towards the front's inward normal
            grasp_angle = off_square(u.agent.tcp.pose.to_transformation_matrix()[0, :3, 0].numpy())
            slack = math.radians(8)  # the door has started to turn
            assert grasp_angle < max(HANDLE_OBLIQUE_MAX, off_square(zeta_a)) + slack, (grasp_angle, off_square(zeta_a))
    finally:
        env.close()


def test_a_drawer_is_pushed_onto_its_stop_slowly():
    """The expert's drawer Close slows the drawer onto its stop (the lead shrinks with what is
    left to close): hitting it fast, the base's momentum pushed an oblique gripper up over the
    bar, and backing off dragged the drawer open again (layout 9's SetTable chain, seeds 1 and
    3). The drawer slides ahead of the fingers on its own momentum, so the slowdown lowers the
    speed it meets the stop with (the last step before it) from ~0.6 m/s to ~0.4-0.5, not to
    zero: 0.58 without it on this seed, 0.39 with it."""
    import numpy as np

    import sims.envs  # noqa: F401
    from mpahrl.robot.fetch_spec import load_fetch_spec
    from mpahrl.robot.sapien_fetch import make_maniskill_env
    from sims.policies.expert import ScriptedExpert

    env = make_maniskill_env(
        "mpahrl/CloseSubtask-v0", obs_mode="state", sim_backend="cpu", render_backend="none", reconfiguration_freq=1
    )
    try:
        u = env.unwrapped
        ex = ScriptedExpert(load_fetch_spec())
        obs, _ = env.reset(seed=0)
        ex.reset(env)
        approach, shut = [], False
        for _ in range(200):
            obs, _, term, trunc, info = env.step(ex.act(obs, env))
            q, qd = float(u.art.get_qpos()[0, 0]), abs(float(u.art.get_qvel()[0, 0]))
            if q < 0.002:
                shut = True
                break
            if q < 0.05:
                approach.append(qd)  # m/s over the last 5 cm, before the stop
            if bool(term[0]) or bool(trunc[0]):
                break
        assert shut and approach, "the drawer was never shut"
        assert approach[-1] < 0.5, np.round(approach, 3)  # the speed it meets the stop with
    finally:
        env.close()
