"""Subtask environments: every env runs without NaN and random actions do not succeed, the
challenging init faces exactly away, driving into furniture ends in a force-limit failure,
bad kwargs fail clearly, and R_MP is maximal on zeta and cannot be farmed by oscillating."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mpahrl.errors import ConfigurationError

CASES = [
    ("Pick", {}),
    ("Place", {"target": 1}),
    ("Open", {}),
    ("Close", {"target": 1, "init": "door_compartment"}),
    ("Navigate", {}),
    ("Pick", {"init": "challenging", "task": "tidy_house"}),
]


@pytest.fixture(scope="module")
def make_env(make_subtask_env):
    return make_subtask_env


@pytest.mark.parametrize(
    "name,kw", CASES, ids=[f"{n}-{k.get('init', 'standard')}-{k.get('task', 'set_table')}" for n, k in CASES]
)
def test_env_runs_200_random_steps_without_nan_and_does_not_succeed(make_env, name, kw):
    env = make_env(name, **kw)
    try:
        obs, info = env.reset(seed=1)
        assert obs.shape == (1, 42)
        assert bool(info["mp_has_path"][0]), "the reference path is planned at reset"
        env.action_space.seed(1)
        succeeded = False
        for _ in range(200):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            assert torch.isfinite(obs).all() and torch.isfinite(r).all()
            succeeded |= bool(info["success"][0])
            if bool(term[0] | trunc[0]):
                env.reset()
        assert not succeeded
        assert env.action_space.shape == (13,)
    finally:
        env.close()


def test_challenging_spawns_are_the_standard_ones_turned_by_pi(make_env):
    """Same positions; the spawns not drawn from G_r (hand-off coverage) face exactly away from
    the target, the G_r ones exactly opposite their standard heading; the robot starts there."""
    from sims.scenes.spawns import HANDOFF_SHARE

    std, hard = make_env("Pick", n_spawns=8), make_env("Pick", init="challenging", n_spawns=8)
    try:
        s, c = std.unwrapped.spawn_poses, hard.unwrapped.spawn_poses
        assert np.allclose(s[:, :2], c[:, :2])
        u = hard.unwrapped
        t = np.asarray(u.sub.target.target.position[:2])
        n_handoff = int(round(HANDOFF_SHARE * 8))
        bearing = np.arctan2(t[1] - c[:, 1], t[0] - c[:, 0])
        err = np.abs((c[:, 2] - bearing + math.pi) % (2 * math.pi) - math.pi)
        assert np.allclose(err[n_handoff:], math.pi, atol=1e-5)
        turn = (c[:n_handoff, 2] - s[:n_handoff, 2]) % (2 * math.pi)
        assert np.allclose(turn, math.pi, atol=1e-5)
        assert u.region.contains(s[:n_handoff]).all(), "the hand-off spawns are poses of G_r"
        hard.reset(seed=0)  # (it may draw another placement variant, with its own spawn set)
        k = int(u._spawn_index[0])
        assert np.allclose(u.agent.robot.get_qpos()[0, :3].numpy(), u.spawn_poses[k], atol=1e-5)
    finally:
        std.close()
        hard.close()


@pytest.mark.parametrize(
    "name,kw", [("Open", {}), ("Open", {"target": 1}), ("Close", {})], ids=["drawer", "fridge", "close-drawer"]
)
def test_open_and_close_spawns_lie_in_ms_habs_front_box(make_env, name, kw):
    """Besides the hand-off share (poses of G_r), an Open / Close starts inside MS-HAB's box in
    front of the articulation (the fridge's root frame, a drawer's handle frame), facing the
    handle up to the yaw noise; the challenging set has the same positions."""
    from sims.scenes.spawns import HANDOFF_SHARE, YAW_NOISE_CLIP, FrontBox

    std, hard = make_env(name, n_spawns=16, **kw), make_env(name, init="challenging", n_spawns=16, **kw)
    try:
        u = std.unwrapped
        box = FrontBox.of(u.ctx.layout.fixture(u.sub.articulation))
        s = u.spawn_poses[int(round(HANDOFF_SHARE * 16)) :]
        assert box.contains(s[:, :2]).all(), box.local(s[:, :2])
        p = box.local(s[:, :2])
        assert np.ptp(p[:, 0]) > 0.3 and np.ptp(p[:, 1]) > 0.3, "spread over the box, not one corner"
        t = np.asarray(u.sub.target.target.position[:2])
        bearing = np.arctan2(t[1] - s[:, 1], t[0] - s[:, 0])
        assert np.all(np.abs((s[:, 2] - bearing + math.pi) % (2 * math.pi) - math.pi) <= YAW_NOISE_CLIP + 1e-6)
        assert np.allclose(hard.unwrapped.spawn_poses[:, :2], u.spawn_poses[:, :2])
    finally:
        std.close()
        hard.close()


def test_driving_into_furniture_fails_on_the_force_limit(make_env):
    env = make_env("Pick", mp_reward=False)
    try:
        env.reset(seed=0)
        a = torch.zeros(13)
        a[11] = 1.0  # full speed forward: the standard spawn faces the table
        failed = False
        for _ in range(300):
            _, _, term, trunc, info = env.step(a)
            if bool(info["fail"][0]):
                failed = True
                break
        assert failed and float(info["cumulative_force"][0]) >= 5000.0
        assert not bool(info["success"][0])
    finally:
        env.close()


def test_mp_reward_switch(make_env):
    on, off = make_env("Navigate"), make_env("Navigate", mp_reward=False)
    try:
        _, i_on = on.reset(seed=2)
        _, i_off = off.reset(seed=2)
        a = torch.zeros(13)
        _, r_on, _, _, i_on = on.step(a)
        _, r_off, _, _, i_off = off.step(a)
        assert float(i_on["r_mp"][0]) > 1.0 and float(i_off["r_mp"][0]) == 0.0
        assert not bool(i_off["mp_has_path"][0])
        assert float(r_on[0]) != float(r_off[0])
    finally:
        on.close()
        off.close()


def test_reference_observation_shows_zeta_ahead_in_the_robot_frame_without_changing_the_reward(make_env):
    """observe_reference adds zeta's timed configuration (now, half a second ahead) minus the
    robot's, base xy in the base frame, also with R_MP off; the reward and r_mp stay those of
    the env without it."""
    from mpahrl.geometry import wrap_angle
    from sims.envs.subtask_env import REFERENCE_AHEAD

    plain, seen = make_env("Navigate", mp_reward=False), make_env("Navigate", mp_reward=False, observe_reference=True)
    try:
        plain.reset(seed=2)
        obs, info = seen.reset(seed=2)
        assert obs.shape == (1, 42 + 11 * len(REFERENCE_AHEAD)) and bool(info["mp_has_path"][0])
        u = seen.unwrapped
        a = torch.zeros(13)
        a[12] = 0.5  # turn in place: the robot leaves zeta, its frame turns
        moved = []
        for _ in range(25):
            _, r0, _, _, _ = plain.step(a)
            obs, r1, _, _, info = seen.step(a)
            assert float(r0[0]) == float(r1[0]) and float(info["r_mp"][0]) == 0.0
            q = u.agent.robot.get_qpos().index_select(1, u._planning_idx)[0]
            for j, ahead in enumerate(REFERENCE_AHEAD):
                ref = obs[0, 42 + 11 * j : 53 + 11 * j]
                d = u.tracker.due(ahead)[0] - q
                yaw = float(q[2])
                rot = torch.tensor([[math.cos(yaw), math.sin(yaw)], [-math.sin(yaw), math.cos(yaw)]])
                assert torch.allclose(ref[:2], rot @ d[:2], atol=1e-5)
                assert abs(float(ref[2]) - float(wrap_angle(d[2]))) < 1e-5
                assert torch.allclose(ref[3:], d[3:], atol=1e-6)
            moved.append(float(torch.linalg.vector_norm(obs[0, 53:55] - obs[0, 42:44])))
        assert max(moved) > 0.05, "half a second ahead lies further along zeta"
    finally:
        plain.close()
        seen.close()


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"layout": 12}, "unknown layout"),
        ({"task": "cook"}, "unknown task"),
        ({"init": "sideways"}, "unknown init mode"),
        ({"target": 7}, "target must be"),
        ({"goal_mode": "circle"}, "goal_mode"),
    ],
)
def test_bad_env_kwargs_fail_clearly(make_env, kw, match):
    with pytest.raises(ConfigurationError, match=match):
        make_env("Pick", **kw)


def test_door_compartment_only_for_closing_the_fridge(make_env):
    with pytest.raises(Exception, match="door_compartment"):
        make_env("Pick", init="door_compartment")


# --- R_MP -------------------------------------------------------------------------------------
def _need_kernel():
    from mpahrl.reward.native_kernel import mp_step_kernel

    if mp_step_kernel() is None:
        pytest.skip("no C compiler for the fused R_MP kernel (tools/setup_cc.sh installs gcc)")


@pytest.fixture(params=[True, False], ids=["native", "torch"])
def native(request):
    """R_MP tests run on both implementations of the step: the fused cpu kernel and the torch ops."""
    if request.param:
        _need_kernel()
    return request.param


def _tracker(spec, native=None):
    from mpahrl.planning.reference_path import ReferencePath
    from mpahrl.reward.mp_reward import PathTracker
    from mpahrl.robot.fetch_spec import PLANNING_JOINTS

    q = np.repeat(spec.rest_qpos[None], 3, axis=0)
    q[1, 0], q[2, 0], q[2, 1] = 1.0, 1.0, 1.0  # an L in the plane
    path = ReferencePath(q, spec.indices(PLANNING_JOINTS))
    t = PathTracker(1, "cpu", native=native)
    t.set_paths(torch.tensor([0]), [path])
    return t, torch.as_tensor(path.densify(0.05).planning_q, dtype=torch.float32)


def test_r_mp_is_maximal_on_the_path_and_decreases_away(spec, native):
    t, w = _tracker(spec, native)
    rng = np.random.default_rng(0)
    for k in range(len(w)):  # follow zeta; at every waypoint, any deviation scores lower
        on = float(t.peek(w[k : k + 1])[0])
        for scale in (0.05, 0.2, 0.5):
            off = w[k : k + 1].clone()
            off[0] += torch.as_tensor(rng.normal(0, scale, 11), dtype=torch.float32)
            assert float(t.peek(off)[0]) < on
        t.step(w[k : k + 1])
    assert float(t.peek(w[-1:])[0]) == pytest.approx(2.5, abs=1e-5)  # at the goal: R_IK = 2 and full progress


def test_r_mp_is_zero_without_a_path(spec, native):
    t, w = _tracker(spec, native)
    t.set_paths(torch.tensor([0]), [None])  # e.g. planning failed for this episode
    for k in (0, len(w) // 2, len(w) - 1):
        assert float(t.step(w[k : k + 1])[0]) == 0.0
    assert int(t.progress[0]) == 0 and not bool(t.has_path[0])


def test_progress_cannot_be_farmed_by_oscillating(spec, native):
    t, w = _tracker(spec, native)
    for k in range(0, 10):
        t.step(w[k : k + 1])
    reached = int(t.progress[0])
    best = float(t.s_traj()[0])
    for _ in range(50):  # back and forth over what was already covered
        t.step(w[0:1])
        t.step(w[reached : reached + 1])
    assert int(t.progress[0]) == reached and float(t.s_traj()[0]) == best
    t.step(w[reached + 3 : reached + 4])
    assert int(t.progress[0]) > reached  # only new waypoints count


def test_longer_path_keeps_other_envs_progress(spec, native):
    """Installing a longer path grows the padded buffers; the other envs' paths and progress stay."""
    from mpahrl.planning.reference_path import ReferencePath
    from mpahrl.reward.mp_reward import PathTracker
    from mpahrl.robot.fetch_spec import PLANNING_JOINTS

    short_q = np.repeat(spec.rest_qpos[None], 2, axis=0)
    short_q[1, 0] = 1.0
    long_q = np.repeat(spec.rest_qpos[None], 2, axis=0)
    long_q[1, 1] = 6.0
    short, long = (ReferencePath(q, spec.indices(PLANNING_JOINTS)) for q in (short_q, long_q))
    w = torch.as_tensor(short.densify(0.05).planning_q, dtype=torch.float32)
    t = PathTracker(2, "cpu", native=native)
    t.set_paths(torch.tensor([0, 1]), [short, short])
    for k in range(8):
        t.step(w[[k, k]])
    before = (t.progress.clone(), t.s_traj().clone(), t.peek(w[[9, 9]]))
    t.set_paths(torch.tensor([0]), [long])  # env 0 resets with a path longer than the buffers
    assert int(t.progress[0]) == 0 and int(t.progress[1]) == int(before[0][1]) > 0
    assert float(t.s_traj()[1]) == float(before[1][1])
    assert float(t.peek(w[[9, 9]])[1]) == pytest.approx(float(before[2][1]), abs=1e-6)


def test_native_step_equals_the_torch_ops():
    """The fused cpu kernel computes the same R_MP and progress as the torch ops: random walks
    in the 11 planning joints, yaw off by whole turns, an env without a path that later gets
    one (the buffers grow), and noisy configurations around the paths."""
    from mpahrl.planning.reference_path import ReferencePath
    from mpahrl.reward.mp_reward import PathTracker

    _need_kernel()
    rng = np.random.default_rng(0)
    paths = [
        ReferencePath(np.cumsum(rng.normal(0, 0.03, (k, 11)), axis=0) + np.eye(11)[2] * 3.0, list(range(11)))
        for k in (40, 90, 260)
    ]
    dense = [torch.as_tensor(p.densify(0.05).planning_q, dtype=torch.float32) for p in paths]
    fast, ref = PathTracker(3, "cpu", native=True), PathTracker(3, "cpu", native=False)
    for t in (fast, ref):
        t.set_paths(torch.arange(3), [paths[0], None, paths[2]])
    for i in range(300):
        if i == 100:
            for t in (fast, ref):
                t.set_paths(torch.tensor([1]), [paths[1]])
        q = torch.stack([d[min(i // 2, len(d) - 1)] for d in dense]) + torch.as_tensor(
            rng.normal(0, 0.05, (3, 11)), dtype=torch.float32
        )
        q[:, 2] += float(rng.choice([0.0, 2 * np.pi, -2 * np.pi]))
        a, b = fast.step(q), ref.step(q)
        assert torch.allclose(a, b, atol=1e-5) and torch.equal(fast.progress, ref.progress), i
    assert int(fast.progress[0]) > 0 and int(fast.progress[2]) > 0


def test_native_kernel_builds_from_source_into_the_cache(tmp_path, monkeypatch):
    """A clean machine compiles the kernel at first use (here into an empty cache)."""
    from mpahrl.reward import native_kernel

    _need_kernel()
    monkeypatch.setenv("MPAHRL_CACHE", str(tmp_path))
    native_kernel.mp_step_kernel.cache_clear()
    try:
        assert native_kernel.mp_step_kernel() is not None
        assert len(list((tmp_path / "native").glob("mp_step_cpu_*.so"))) == 1
    finally:
        native_kernel.mp_step_kernel.cache_clear()


def test_native_kernel_falls_back_to_torch_without_a_compiler(tmp_path, monkeypatch):
    from mpahrl.errors import EnvironmentSetupError
    from mpahrl.reward import native_kernel
    from mpahrl.reward.mp_reward import PathTracker

    monkeypatch.setenv("MPAHRL_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    native_kernel.mp_step_kernel.cache_clear()
    try:
        with pytest.warns(RuntimeWarning, match="fused cpu kernel is unavailable"):
            assert PathTracker(1, "cpu")._native is None
        with pytest.raises(EnvironmentSetupError, match="C compiler"):
            PathTracker(1, "cpu", native=True)
    finally:
        native_kernel.mp_step_kernel.cache_clear()


def test_a_seed_replays_exactly_with_reconfiguration(make_env):
    """With ``reconfiguration_freq=1`` an episode depends on its seed only, not on the episodes
    before it (a plain reset keeps PhysX contact caches: see the README)."""
    from sims.policies.expert import run_expert

    env = make_env("Place", task="tidy_house", reconfiguration_freq=1)
    rng = np.random.default_rng(0)
    actions = [torch.as_tensor(rng.uniform(-1, 1, 13), dtype=torch.float32) for _ in range(15)]

    def episode(seed):
        obs, _ = env.reset(seed=seed)
        out = [obs.clone()]
        for a in actions:
            out.append(env.step(a)[0].clone())
        return torch.stack(out)

    try:
        first = episode(1)
        run_expert(env, 0)  # an episode with contacts in between
        again = episode(1)
    finally:
        env.close()
    assert torch.equal(first, again)


# --- R_MP readings: q* in time, the way back to rest --------------------------------------------
def _arm_path(spec):
    """zeta with a base stage (1 m forward) then an arm stage (shoulder lift up 0.8 rad)."""
    from mpahrl.planning.reference_path import ReferencePath
    from mpahrl.robot.fetch_spec import PLANNING_JOINTS

    q = np.repeat(spec.rest_qpos[None], 3, axis=0)
    q[1:, 0] = 1.0
    q[2, spec.index("shoulder_lift_joint")] -= 0.8
    return ReferencePath(q, spec.indices(PLANNING_JOINTS))


@pytest.mark.parametrize("q_star", ["time", "goal"])
def test_standing_still_earns_far_less_than_tracking_zeta(spec, q_star):
    from mpahrl.reward.mp_reward import PathTracker, _timing

    path = _arm_path(spec)
    dense = path.densify(0.05)
    due = _timing(dense.planning_q, 0.5)
    w = torch.as_tensor(dense.planning_q, dtype=torch.float32)
    returns = {}
    for policy in ("still", "track"):
        t = PathTracker(1, "cpu", q_star=q_star, speed_fraction=0.5, time_steps=200)
        t.set_paths(torch.tensor([0]), [path])
        total = 0.0
        for step in range(100):
            k = int(np.searchsorted(due, step)) if policy == "track" else 0
            total += float(t.step(w[min(k, len(w) - 1)][None])[0])
        returns[policy] = total
    if q_star == "time":
        assert returns["track"] > 200.0, returns  # ~2.5 per step on the timed reference
    assert returns["still"] < 0.4 * returns["track"], returns


def test_after_the_handoff_rmp_tracks_the_way_back_to_rest(spec, native):
    from mpahrl.reward.mp_reward import PathTracker, return_path

    zeta = _arm_path(spec)
    back = return_path(zeta, zeta.planning_q[-1, :3])
    assert np.allclose(back.planning_q[-1], zeta.planning_q[1]), "it ends at rest at zeta's base goal"
    t = PathTracker(1, "cpu", native=native, q_star="time", time_steps=400)
    t.set_paths(torch.tensor([0]), [zeta], [back])
    end = torch.as_tensor(zeta.planning_q[-1:], dtype=torch.float32)
    rest = torch.as_tensor(back.planning_q[-1:], dtype=torch.float32)
    for _ in range(150):
        t.step(end)  # at zeta's end (the grasp) long enough to be on time
    at_grasp = float(t.peek(end)[0])
    t.handoff(torch.tensor([True]), end[:, :3])
    assert bool(t.returning[0])
    hover = [float(t.step(end)[0]) for _ in range(60)]
    t2 = PathTracker(1, "cpu", native=native, q_star="time", time_steps=400)
    t2.set_paths(torch.tensor([0]), [zeta], [back])
    for _ in range(150):
        t2.step(end)
    t2.handoff(torch.tensor([True]), end[:, :3])
    going = [float(t2.step(rest)[0]) for _ in range(60)]
    assert sum(going) > 1.5 * sum(hover), (sum(going), sum(hover))
    assert going[-1] > at_grasp - 1e-4, "back at rest pays at least what the grasp paid"
    assert hover[-1] < 1.0, "hovering at zeta's end no longer pays"
