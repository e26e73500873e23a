"""The sequential task envs: live hand-offs, the progressive check, the episode runner with the
scripted expert, and ``mpahrl evaluate`` (resumable, JSON, metrics)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mpahrl.errors import ConfigurationError


@pytest.fixture(scope="module")
def tidy(task_env_kwargs):
    import sims.envs  # noqa: F401
    from mpahrl.robot.sapien_fetch import make_maniskill_env

    env = make_maniskill_env(
        "mpahrl/TidyHouse-v0", obs_mode="state", render_backend="none", sim_backend="cpu", **task_env_kwargs
    )
    yield env
    env.close()


def _zero(env):
    return torch.zeros(env.action_space.shape)


def test_a_hand_off_takes_the_live_state(tidy):
    from sims.scenes.start_state import put

    u = tidy.unwrapped
    tidy.reset(seed=1)
    assert (u.pointer, u.sub.type, u.current) == (0, "navigate", "0:navigate")
    can = u.scene_builder.movable_objects["chef_can"]
    planned = np.asarray(u.sub.target.target.position)
    moved = torch.as_tensor(planned + np.array([0.03, -0.02, 0.0]), dtype=torch.float32)
    put(can, torch.arange(1), moved, can.pose.q)  # as if the Navigate had bumped it
    for _ in range(3):
        tidy.step(_zero(tidy))
    u.advance()
    assert (u.pointer, u.sub.type) == (1, "pick")
    live = can.pose.p[0].numpy()
    assert np.allclose(u.sub.target.target.position, live, atol=1e-4)  # the object where it lies
    assert np.allclose(u.region.target["position"][:2], live[:2], atol=1e-4)
    assert int(u.subtask_steps()[0]) == 0
    zeta = u.reference_path(0)
    assert zeta is not None
    q = u.agent.robot.get_qpos()[0].numpy().astype(np.float64)
    from mpahrl.robot.fetch_spec import PLANNING_JOINTS

    assert np.allclose(zeta.planning_q[0], q[u.fetch_spec.indices(PLANNING_JOINTS)], atol=1e-5)  # from where it is
    _, _, term, _, info = tidy.step(_zero(tidy))
    assert int(info["subtask"][0]) == 1 and int(info["subtask_type_id"][0]) == 0 and not bool(term[0])
    assert int(u.subtask_steps()[0]) == 1


def test_a_placed_object_that_leaves_its_goal_fails_the_episode(tidy):
    from sims.scenes.start_state import put

    u = tidy.unwrapped
    tidy.reset(seed=0)
    for _ in range(4):  # to the Navigate after Place(chef_can), skipping the subtasks
        u.advance()
    assert u.current == "4:navigate" and u.placed == ["chef_can"]
    can = u.scene_builder.movable_objects["chef_can"]
    goal = torch.as_tensor(u.ctx.task.object("chef_can").goal_position, dtype=torch.float32)
    put(can, torch.arange(1), goal, can.pose.q)
    _, _, term, _, info = tidy.step(_zero(tidy))
    assert bool(info["progressive_ok"][0]) and not bool(term[0])
    put(can, torch.arange(1), goal + torch.tensor([0.3, 0.0, 0.0]), can.pose.q)
    _, _, term, _, info = tidy.step(_zero(tidy))
    assert bool(term[0]) and bool(info["fail"][0]) and not bool(info["success"][0])
    assert u.end_reason == "progressive_check"


def test_the_expert_chains_subtasks_without_teleporting(tidy):
    """Navigate -> Pick -> Navigate carrying: each subtask starts where the last one ended."""
    from mpahrl.apps.chain.runner import expert_policies, run_task_episode

    u = tidy.unwrapped
    ends = {}

    def on_step(env, info):
        ends.setdefault(u.pointer, u.agent.robot.get_qpos()[0].numpy().copy())

    ep = run_task_episode(tidy, expert_policies(tidy), seed=1, max_steps=230, on_step=on_step)
    assert ep.completed >= 2, ep.subtasks
    assert [s.type for s in ep.subtasks[:3]] == ["navigate", "pick", "navigate"]
    assert ep.subtasks[0].success and ep.subtasks[1].success
    assert u.rules.carrying and bool(u.grasped()[0])  # the can is in the hand, from the real grasp
    assert u.held_grasp is not None
    assert sum(len(s.base) for s in ep.subtasks) > 10
    a, b = ep.subtasks[0], ep.subtasks[1]
    assert np.allclose(b.base[0][:2], a.base[-1][:2], atol=0.05)  # no jump at the hand-off
    assert b.region_xy and b.zeta_xy and np.allclose(b.zeta_xy[0], b.base[0][:2], atol=0.02)
    assert b.handoff_in_region  # the expert's Navigate ended in the Pick's live G_r


class _Idle:
    """A policy that does nothing; with ``skip`` it hands over to the next subtask at its first
    step (a Navigate that stops where it started)."""

    def __init__(self, skip: bool = False) -> None:
        self.skip = skip

    def reset(self, env) -> None:
        pass

    def act(self, obs, env):
        if self.skip:
            env.unwrapped.advance()
        return _zero(env)


def test_a_hand_off_outside_the_region_is_reported_as_such(tidy):
    from mpahrl.apps.chain.metrics import summarize
    from mpahrl.apps.chain.runner import run_task_episode

    u = tidy.unwrapped
    policies = {"navigate": _Idle(skip=True), "pick": _Idle(), "place": _Idle()}
    ep = run_task_episode(tidy, policies, seed=0)
    pick = ep.subtasks[-1]
    assert pick.name == "1:pick(chef_can)" and not pick.success and pick.cause == "timeout"
    assert not pick.handoff_in_region  # the robot stayed at the Navigate's spawn, far from G_r
    assert not u.region.contains(torch.as_tensor(pick.base[0], dtype=torch.float32)[None])[0]
    m = summarize([ep.to_json()])
    assert m["handoffs_outside_region"] == 1
    assert m["failure_causes"] == {"handoff_outside_region/timeout": 1}


def test_recovery_retries_a_forced_drop_and_completes(tidy):
    """The can is knocked out of the hand on the way to its goal: the Navigate ends at once
    with object_dropped, recovery goes back to the can where it now lies, picks it again and
    places it on its goal."""
    from mpahrl.apps.chain.runner import expert_policies, run_task_episode
    from sims.scenes.start_state import put

    u = tidy.unwrapped
    can = u.scene_builder.movable_objects["chef_can"]
    seen = {}

    def on_step(env, info):
        if "start" not in seen:
            seen["start"] = (can.pose.p.clone(), can.pose.q.clone())  # where the first Pick found it
        if u.current == "2:navigate" and "drop" not in seen and int(u.subtask_steps()[0]) == 10:
            seen["drop"] = u.retries_used
            put(can, torch.arange(1), *seen["start"])  # back on its receptacle, out of the hand
        if u.pointer >= 4:  # placed: enough for this test
            u.stop()

    u.max_retries = 1
    try:
        ep = run_task_episode(tidy, expert_policies(tidy), seed=1, on_step=on_step)
    finally:
        u.max_retries = 0
    names = [(s.name, s.attempt, s.success, s.cause) for s in ep.subtasks]
    assert seen.get("drop") == 0, names
    dropped = next(s for s in ep.subtasks if s.cause == "object_dropped")
    assert dropped.name == "2:navigate" and dropped.steps <= 15, names  # interrupted, not run to its horizon
    assert u.first_failure == (2, "object_dropped") and ep.retries == 1
    after = ep.subtasks[ep.subtasks.index(dropped) + 1 :]
    assert [(s.name, s.success) for s in after[:4]] == [
        ("0:navigate", True),
        ("1:pick(chef_can)", True),
        ("2:navigate", True),
        ("3:place(chef_can)", True),
    ], names
    assert "chef_can" in u.placed and u.teleports == 0


def test_bad_task_env_arguments_are_named():
    import gymnasium as gym

    import sims.envs  # noqa: F401

    with pytest.raises(ConfigurationError, match="num_envs=1"):
        gym.make("mpahrl/TidyHouse-v0", num_envs=2)
    with pytest.raises(ConfigurationError, match="unknown subtask type"):
        gym.make("mpahrl/SetTable-v0", rules={"grab": {}})
    with pytest.raises(ConfigurationError, match="horizon"):
        gym.make("mpahrl/SetTable-v0", rules={"pick": {"horizonn": 3}})


def test_an_unknown_env_key_is_a_typed_error(tmp_path):
    from mpahrl.apps.chain.evaluate import TaskEvalConfig, make_task_env

    with pytest.raises(ConfigurationError, match="foo"):
        make_task_env(TaskEvalConfig(task="tidy_house", out=str(tmp_path), env={"foo": 1}), 0)


def test_policy_specs():
    from mpahrl.apps.chain.evaluate import parse_policies

    assert set(parse_policies("expert").values()) == {"expert"}
    with pytest.raises(ConfigurationError, match="names no policy for"):
        parse_policies("pick=expert")
    with pytest.raises(ConfigurationError, match="unknown subtask type"):
        parse_policies("grab=expert,expert")
    with pytest.raises(ConfigurationError, match="does not exist"):
        parse_policies("pick=/no/such/run,expert")


def test_a_checkpoints_action_rules_travel_with_it(tmp_path, monkeypatch):
    """A Navigate trained with the arm stowed runs stowed in the chain; --env rules still win."""
    from types import SimpleNamespace

    from mpahrl.apps.chain import evaluate as ev
    from mpahrl.apps.train import checkpoints, policy_eval

    run = tmp_path / "nav_run"
    run.mkdir()
    trained = SimpleNamespace(
        env=SimpleNamespace(
            env_id="mpahrl/NavigateSubtask-v0", rules={"arm_control": "stow", "horizon": 9}, observe_reference=False
        )
    )
    monkeypatch.setattr(checkpoints, "read_checkpoint", lambda p: p)
    monkeypatch.setattr(policy_eval, "config_of", lambda cp: trained)
    cfg = ev.TaskEvalConfig(task="tidy_house", policies=f"{run},expert", out=str(tmp_path))
    assert ev.env_rules(cfg) == {"navigate": {"arm_control": "stow"}}, "only the action-defining field travels"
    cfg = ev.TaskEvalConfig(
        task="tidy_house",
        policies=f"{run},expert",
        out=str(tmp_path),
        env={"rules": {"navigate": {"arm_control": "policy"}, "pick": {"horizon": 50}}},
    )
    assert ev.env_rules(cfg) == {"navigate": {"arm_control": "policy"}, "pick": {"horizon": 50}}
    assert ev.env_rules(ev.TaskEvalConfig(task="tidy_house", out=str(tmp_path))) == {}
    assert ev.observe_reference(cfg) == {}
    trained.env.observe_reference = True  # a policy that sees zeta: the env then observes it for all
    cfg = ev.TaskEvalConfig(task="tidy_house", policies=f"{run},expert", out=str(tmp_path))
    assert ev.observe_reference(cfg) == {"observe_reference": True}
    off = ev.TaskEvalConfig(
        task="tidy_house", policies=f"{run},expert", out=str(tmp_path), env={"observe_reference": False}
    )
    with pytest.raises(ConfigurationError, match="observe_reference"):
        ev.observe_reference(off)


def test_a_policy_trained_without_zeta_drops_it_from_an_env_that_observes_it():
    """In a chain where another policy observes zeta, the env appends its block; a policy
    trained on the 42-D observation gets the first 42 dims, and another width is refused."""
    from types import SimpleNamespace

    import gymnasium as gym

    from mpahrl.apps.train.evaluation import SB3Policy
    from sims.envs.subtask_env import REFERENCE_DIMS

    seen = []

    class Model:
        observation_space = gym.spaces.Box(-1.0, 1.0, (42,))

        def predict(self, o, deterministic=True):
            seen.append(o)
            return np.zeros((1, 13), np.float32), None

    policy = SB3Policy(Model())
    obs = torch.arange(42 + REFERENCE_DIMS, dtype=torch.float32)
    policy.act(obs, SimpleNamespace())
    assert seen[-1].shape == (1, 42) and np.array_equal(seen[-1][0], obs[:42].numpy())
    policy.act(obs[:42], SimpleNamespace())
    assert seen[-1].shape == (1, 42)
    with pytest.raises(ConfigurationError, match="observe_reference"):
        policy.act(obs[:50], SimpleNamespace())


def test_metrics_count_progress_and_causes():
    from mpahrl.apps.chain.metrics import summarize

    def ep(completed, reason, in_region=True):
        subs = [{"index": i, "name": f"{i}:t", "cause": None, "handoff_in_region": True} for i in range(completed + 1)]
        subs[-1].update(cause=None if reason == "success" else reason, handoff_in_region=in_region)
        return dict(
            task="t",
            layout=0,
            seed=0,
            n_subtasks=4,
            completed=completed,
            success=reason == "success",
            end_reason=reason,
            steps=10,
            seconds=1.0,
            subtasks=subs[:4],
        )

    m = summarize([ep(4, "success"), ep(1, "timeout"), ep(2, "timeout", in_region=False), ep(0, "force_limit")])
    assert m["task_success"] == 0.25
    assert m["progressive_completion"] == [0.75, 0.5, 0.25, 0.25]
    assert m["conditional_success"] == [0.75, 2 / 3, 0.5, 1.0]
    assert m["failure_causes"] == {"timeout": 1, "handoff_outside_region/timeout": 1, "force_limit": 1}
    assert m["handoffs_outside_region"] == 1
    iso = [dict(layout=0, index=i, episodes=2, success_once=r) for i, r in enumerate([1.0, 0.5, 1.0, 0.5])]
    m = summarize([ep(4, "success")], iso)
    assert m["isolated_success"] == [1.0, 0.5, 1.0, 0.5] and m["isolated_product"] == [1.0, 0.5, 0.5, 0.25]


def test_an_isolated_subtask_runs_in_its_subtask_env(tmp_path, task_env_kwargs):
    from mpahrl.apps.chain.evaluate import IsolatedJob, TaskEvalConfig, run_isolated_job

    cfg = TaskEvalConfig(task="tidy_house", layouts=(0,), isolated=1, out=str(tmp_path), env=task_env_kwargs)
    rec = run_isolated_job(IsolatedJob(cfg, 0, 1))  # the first Pick (chef_can), alone
    assert rec["type"] == "pick" and rec["episodes"] == 1 and rec["success_once"] in (0.0, 1.0)
    assert IsolatedJob(cfg, 0, 1).path.is_file()


def test_evaluate_cli_writes_metrics_and_resumes(tmp_path, task_env_kwargs, monkeypatch):
    from mpahrl.cli import main

    out = tmp_path / "eval"
    env = json.dumps(task_env_kwargs)
    args = ["evaluate", "--task", "tidy_house", "--layouts", "0", "--episodes", "1", "--max-steps", "40"]
    args += ["--out", str(out), "--env", env, "--json"]
    assert main(args) == 0
    ep_file = out / "episodes" / "layout00_seed0.json"
    rec = json.loads(ep_file.read_text())
    assert rec["steps"] == 40 and rec["end_reason"] == "step_cap" and rec["subtasks"][0]["type"] == "navigate"
    m = json.loads((out / "metrics.json").read_text())
    assert m["episodes"] == 1 and len(m["progressive_completion"]) == 20 and (out / "progressive.png").is_file()
    assert "region_xy" not in json.loads((out / "episodes.json").read_text())[0]["subtasks"][0]
    assert (out / "plots" / "layout00_seed0.png").stat().st_size > 10_000
    import imageio

    frames = imageio.mimread(out / "videos" / "layout00_seed0.mp4", memtest=False)
    assert len(frames) >= 10 and frames[0].shape[2] == 3
    mtime = ep_file.stat().st_mtime_ns
    assert main(args + ["--workers", "2"]) == 0  # resumed: the stored episode is not run again
    assert ep_file.stat().st_mtime_ns == mtime
    with pytest.raises(SystemExit):
        main(args[:-5] + ["--out", str(out), "--handoff", "sideways"])
    assert main(args[:-5] + ["--handoff", "point", "--out", str(out), "--env", env]) == 2  # another config
    from mpahrl.apps import source_hash as sh

    monkeypatch.setattr(sh, "source_hash", lambda: "0123456789ab")  # as if the code had changed since
    monkeypatch.setattr("mpahrl.apps.chain.evaluate.source_hash", sh.source_hash)
    assert main(args) == 2, "episodes of other code are not resumed"
    assert ep_file.stat().st_mtime_ns == mtime


def test_recovery_retries_a_failed_subtask_from_its_navigate(tidy):
    u = tidy.unwrapped
    u.max_retries = 1
    try:
        tidy.reset(seed=2)
        u.advance()
        assert u.current == "1:pick(chef_can)"
        failed = np.asarray(u.reference_path(0).waypoints[-1])  # the grasp this attempt went for
        for _ in range(u.horizon):  # doing nothing: the Pick times out ...
            _, _, term, _, info = tidy.step(_zero(tidy))
        assert not bool(term[0]) and u.current == "0:navigate"  # ... and is retried from its Navigate
        assert u.retries_used == 1 and u.first_failure == (1, "timeout") and int(info["retries"][0]) == 1
        assert int(u.subtask_steps()[0]) == 0 and u.reference_path(0) is not None
        u.advance()
        again = np.asarray(u.reference_path(0).waypoints[-1])
        assert not _same_grasp(u, again, failed)  # the retry goes in another way
        for _ in range(u.horizon):
            _, _, term, _, info = tidy.step(_zero(tidy))
        assert bool(term[0]) and u.end_reason == "timeout"  # one retry per subtask, then the episode ends
    finally:
        u.max_retries = 0


def test_teleport_skips_navigate_and_puts_the_robot_at_a_spawn(tidy):
    u = tidy.unwrapped
    u.teleport = True
    try:
        tidy.reset(seed=0)
        assert u.current == "1:pick(chef_can)" and u.teleports == 1
        q = u.agent.robot.get_qpos()[0].numpy()
        target = np.asarray(u.sub.target.target.position)
        assert np.hypot(*(q[:2] - target[:2])) < 3.5  # a standard spawn of the Pick, not the Navigate's
        zeta = u.reference_path(0)
        assert zeta is not None and np.allclose(zeta.planning_q[0, :3], q[:3], atol=1e-5)
        _, _, term, _, info = tidy.step(_zero(tidy))
        assert not bool(term[0]) and float(info["cumulative_force"][0]) < 1.0  # put down clear of the furniture
        u.advance()
        assert u.current == "3:place(chef_can)" and u.teleports == 2
    finally:
        u.teleport = False


def test_teleport_and_teleport_free_differ_only_in_the_hand_off(tidy):
    """The same seed's Pick starts, with and without --teleport, from the same scene (objects,
    articulations), the same arm and torso, the same target and rules: only the base pose the
    hand-off put the robot at differs."""
    u = tidy.unwrapped

    def pick_start(teleport: bool):
        u.teleport = teleport
        try:
            tidy.reset(seed=3)
            if not teleport:
                u.advance()  # the Navigate handed over where it stands
            assert u.current == "1:pick(chef_can)"
            objs = {n: o.pose.raw_pose[0].numpy().copy() for n, o in u.scene_builder.movable_objects.items()}
            arts = {n: a.get_qpos()[0].numpy().copy() for n, a in u.scene_builder.articulations.items()}
            q = u.agent.robot.get_qpos()[0].numpy().copy()
            return objs, arts, q, u.sub.target, u.rules_config
        finally:
            u.teleport = False

    a, b = pick_start(False), pick_start(True)
    for n in a[0]:
        assert np.allclose(a[0][n], b[0][n], atol=1e-5), n
    for n in a[1]:
        assert np.allclose(a[1][n], b[1][n], atol=1e-5), n
    assert np.allclose(a[2][3:], b[2][3:], atol=1e-5)  # torso, head, arm, gripper as they were
    assert np.hypot(*(a[2][:2] - b[2][:2])) > 0.05  # the base: the spawn of the Navigate vs the Pick's
    assert a[3] == b[3] and a[4] == b[4]


def _same_grasp(u, q1, q2) -> bool:
    """The same approach (from above or the side) with the base within 0.3 m and 0.6 rad."""
    from mpahrl.geometry import wrap_angle
    from mpahrl.ik.arm_kinematics import ArmChain
    from mpahrl.robot.fetch_spec import ARM_JOINTS, TORSO_JOINT

    cols = [u.fetch_spec.index(TORSO_JOINT), *u.fetch_spec.indices(ARM_JOINTS)]
    chain = ArmChain(u.fetch_spec)
    down = [chain.forward(np.asarray(q, dtype=np.float64)[cols][None])[1][0, 2, 0] < -0.7 for q in (q1, q2)]
    near = np.hypot(*(q1[:2] - q2[:2])) <= 0.3 and abs(float(wrap_angle(q1[2] - q2[2]))) <= 0.6
    return down[0] == down[1] and near


def test_an_object_out_of_reach_ends_the_episode_as_unreachable(tidy):
    from sims.scenes.start_state import put

    u = tidy.unwrapped
    tidy.reset(seed=3)
    can = u.scene_builder.movable_objects["chef_can"]
    p = can.pose.p[0].clone()
    p[2] = 2.6  # above any reach (it falls, but the hand-off reads it where it is)
    put(can, torch.arange(1), p, can.pose.q)
    u.advance()
    assert u.end_reason == "unreachable" and u.region.empty and u.first_failure == (1, "unreachable")
    _, _, term, _, info = tidy.step(_zero(tidy))
    assert bool(term[0]) and bool(info["fail"][0])


def test_a_navigate_done_within_the_retry_step_gets_its_own_record(tidy):
    """After a Pick times out in G_r, the retry's Navigate is done at once (the base is in G_r,
    at rest) and hands on within the same step: the runner still records it, as a success."""
    from mpahrl.apps.chain.runner import expert_policies, run_task_episode

    class StandInRegion:  # a "Pick" that puts the robot on a G_r member and holds the arm at rest
        def reset(self, env):
            u = env.unwrapped
            q = u.fetch_spec.rest_qpos.copy()
            q[:3] = u.region.q[0, :3]
            u.agent.robot.set_qpos(torch.as_tensor(q[None], dtype=torch.float32))
            u.agent.robot.set_qvel(torch.zeros_like(u.agent.robot.get_qvel()))

        def act(self, obs, env):
            from sims.envs.subtasks.navigate import stow_action

            u = env.unwrapped
            return stow_action(_zero(env)[None], u.agent.robot.get_qpos(), u.fetch_spec, False)[0]

    u = tidy.unwrapped
    u.max_retries = 1
    try:
        policies = {**expert_policies(tidy), "pick": StandInRegion()}
        ep = run_task_episode(tidy, policies, seed=1, max_steps=1200)
    finally:
        u.max_retries = 0
    starts = [(s.index, s.after) for s in u.starts]
    assert starts[:4] == [(0, None), (1, None), (0, "timeout"), (1, None)], starts
    recs = [(r.index, r.success, r.cause, r.steps) for r in ep.subtasks]
    assert recs[0][:3] == (0, True, None) and recs[1][:3] == (1, False, "timeout")
    assert recs[2] == (0, True, None, 0), "the Navigate of the retry, done in the step it began"
    assert recs[3][:3] == (1, False, "timeout") and ep.end_reason == "timeout"


def test_a_retry_start_touching_furniture_is_freed_back_then_aside():
    """The starts tried for a robot that touches the furniture: the live one, then the base
    moved straight back, to its left, to its right, back-left and back-right, 3 to 15 cm."""
    import math

    import numpy as np

    from sims.envs.task_env import FREED_START_STEPS, SequentialTaskEnv

    q = np.zeros(15)
    q[:3] = (1.0, 2.0, math.pi / 2)  # facing +y
    starts = list(SequentialTaskEnv._freed_starts(q))
    assert np.array_equal(starts[0], q) and len(starts) == 1 + 5 * len(FREED_START_STEPS)
    moves = np.array([s[:2] - q[:2] for s in starts[1:6]])
    d, h = FREED_START_STEPS[0], FREED_START_STEPS[0] * math.sqrt(0.5)
    assert np.allclose(moves, [[0.0, -d], [-d, 0.0], [d, 0.0], [-h, -h], [h, -h]])  # back, left, right, diagonals
    assert all(np.array_equal(s[2:], q[2:]) for s in starts)  # heading and arm kept


def test_the_record_keeps_the_cause_of_an_attempt_whose_retry_ended_the_episode():
    """An Open fails at the force limit; its retry hands over to the Navigate before it, whose
    live G_r is empty, in the same (last) step. The Open's record says force_limit and the
    Navigate's says unreachable (the Open's was overwritten by the end reason before)."""
    from types import SimpleNamespace

    import torch

    from mpahrl.apps.chain.runner import run_task_episode
    from sims.envs.task_env import SubtaskStart

    class Chain:  # a stand-in SequentialTaskEnv: Navigate 0, Open 1
        def __init__(self) -> None:
            self.unwrapped, self.step_cap = self, 50
            self.chain = [SimpleNamespace(type="navigate"), SimpleNamespace(type="open")]
            self.task_name, self.layout_index = "set_table", 0
            self.retries_used, self.first_failure, self.ideal_grasp_paths, self.attempt = 0, None, 0, 0
            self.handoff_in_region, self.region = True, SimpleNamespace(empty=True)
            self.agent = SimpleNamespace(robot=SimpleNamespace(get_qpos=lambda: torch.zeros(1, 15)))

        def reset(self, seed=None):
            self.t, self.pointer, self.end_reason = 0, 0, None
            self.starts = [SubtaskStart(0, 0, None)]
            self.sub = SimpleNamespace(type="navigate")
            return None, {}

        current = property(lambda self: self.subtask_name(self.pointer))

        def subtask_name(self, i: int) -> str:
            return f"{i}:{self.chain[i].type}"

        def reference_path(self, k: int):
            return None

        def step(self, action):
            self.t += 1
            if self.t == 3:  # Navigate done: the Open begins
                self.pointer, self.sub = 1, SimpleNamespace(type="open")
                self.starts.append(SubtaskStart(1, 0, None))
            if self.t == 6:  # the Open fails; the retry's hand-off to Navigate 0 finds no G_r
                self.retries_used, self.first_failure = 1, (1, "force_limit")
                self.pointer, self.sub, self.end_reason = 0, SimpleNamespace(type="navigate"), "unreachable"
                self.starts.append(SubtaskStart(0, 1, "force_limit"))
                return None, 0.0, torch.tensor([True]), torch.tensor([False]), {}
            return None, 0.0, torch.tensor([False]), torch.tensor([False]), {}

    policy = SimpleNamespace(reset=lambda env: None, act=lambda obs, env: None)
    ep = run_task_episode(Chain(), {"navigate": policy, "open": policy}, 0)
    assert [(r.index, r.success, r.cause) for r in ep.subtasks] == [
        (0, True, None),
        (1, False, "force_limit"),
        (0, False, "unreachable"),
    ]
    assert ep.end_reason == "unreachable" and ep.completed_without_recovery == 1
    # the retry went back to the Navigate and ended there: the Navigate it had completed before
    # still counts (the final pointer, 0, would read below the rate without recovery)
    assert ep.final_pointer == 0 and ep.completed == 1


def test_a_retry_plans_with_a_larger_budget_and_another_seed(tidy):
    """Planning is seeded: a retry of a subtask whose planning failed would fail the same way
    with the same seed and budget, so the attempt-th retry plans with (1 + attempt) times the
    budget and another seed."""
    from mpahrl.planning.config import PlannerConfig

    base = PlannerConfig(check_budget=1000, time_budget=2.0, seed=5)
    assert base.for_retry(0) is base
    r2 = base.for_retry(2)
    assert (r2.check_budget, r2.time_budget, r2.seed) == (3000, 6.0, 7)
    u = tidy.unwrapped
    tidy.reset(seed=0)
    u.advance()  # a live hand-off: zeta is planned from the robot's configuration
    seen = []

    class Failed:
        ok, reason = False, "timeout"

    real = u.ctx.plan
    u.ctx.plan = lambda sub, pose, region, cfg, *a, **k: (seen.append(cfg), (Failed(), "region"))[1]
    try:
        u._retries[u.pointer] = 2
        u._path_cache.clear()
        assert u.reference_path(0) is None
        assert seen and all(c.check_budget == 3 * PlannerConfig().check_budget and c.seed == 2 for c in seen)
        assert u.planning_failure.startswith("timeout")  # the runner's record of the attempt keeps it
    finally:
        u.ctx.plan = real
        u._retries.clear()
        u._path_cache.clear()


def test_an_open_plans_to_the_members_where_the_navigate_stopped(task_env_kwargs):
    """The Navigate before a handle chooses its member by the member's own arm; the Open's
    target score from where the base stands could prefer another member and drive there first
    (layout 8: 0.3 m and 4.2 rad, then a timeout). Its zeta goes to the members whose base is
    within HANDOFF_KEEP of where the robot stands, and of those the ones within HANDOFF_SIDEWAYS
    of its heading (a differential base shifts sideways only by turning away and back)."""
    import sims.envs  # noqa: F401
    from mpahrl.geometry import wrap_angle
    from mpahrl.robot.sapien_fetch import make_maniskill_env
    from sims.envs.task_env import HANDOFF_KEEP, HANDOFF_SIDEWAYS

    env = make_maniskill_env(
        "mpahrl/SetTable-v0", obs_mode="state", render_backend="none", sim_backend="cpu", **task_env_kwargs
    )
    try:
        u = env.unwrapped
        env.reset(seed=0)
        u.advance()
        assert u.sub.type == "open"
        members = u.region.q.astype(np.float64)
        assert not len(u._plan_region.q) < len(members)  # the start pose is nowhere near the drawer
        m = members[len(members) // 2]
        env.reset(seed=0)
        q = u.agent.robot.get_qpos().clone()
        # 3 cm on along the member's heading, turned 0.05 rad: the member itself lies ahead of the base
        off = np.array([0.03 * np.cos(m[2]), 0.03 * np.sin(m[2]), 0.05])
        q[0, :3] = torch.as_tensor(m[:3] + off, dtype=q.dtype)
        u.agent.robot.set_qpos(q)
        env.step(_zero(env))
        u.advance()
        live = u.agent.robot.get_qpos()[0, :3].numpy().astype(np.float64)
        kept = u._plan_region.q.astype(np.float64)
        assert 0 < len(kept) < len(members)
        assert (np.hypot(*(kept[:, :2] - live[:2]).T) <= HANDOFF_KEEP[0]).all()
        assert (np.abs(wrap_angle(kept[:, 2] - live[2])) <= HANDOFF_KEEP[1]).all()
        end = u.reference_path(0).waypoints[-1]
        assert np.hypot(*(end[:2] - live[:2])) <= HANDOFF_KEEP[0]
        # of those, the ones the base drives to straight: within HANDOFF_SIDEWAYS of its heading
        c, s = np.cos(live[2]), np.sin(live[2])
        side = np.abs(-s * (kept[:, 0] - live[0]) + c * (kept[:, 1] - live[1]))
        assert (side <= HANDOFF_SIDEWAYS).all()
        near = members[np.hypot(*(members[:, :2] - live[:2]).T) <= HANDOFF_KEEP[0]]
        assert len(kept) < len(near)  # some members near the base lay to its side
    finally:
        env.close()


def test_a_fixed_seed_set_table_episode_with_the_expert_completes(task_env_kwargs):
    """The whole of SetTable on layout 0 (the bowl from the drawer and the apple from the fridge
    to the table, the drawer and the fridge opened and closed again), teleport-free, the
    scripted expert for every subtask, with recovery: all 16 subtasks in order."""
    import sims.envs  # noqa: F401
    from mpahrl.apps.chain.runner import expert_policies, run_task_episode
    from mpahrl.robot.sapien_fetch import make_maniskill_env

    env = make_maniskill_env(
        "mpahrl/SetTable-v0",
        obs_mode="state",
        render_backend="none",
        sim_backend="cpu",
        max_retries=2,
        **task_env_kwargs,
    )
    try:
        ep = run_task_episode(env, expert_policies(env), seed=0)
    finally:
        env.close()
    assert ep.success and ep.end_reason == "success", [(s.name, s.cause) for s in ep.subtasks]
    assert ep.completed == ep.n_subtasks == 16
    done = [s.index for s in ep.subtasks if s.success]
    assert done == sorted(done) and set(done) == set(range(16))  # each subtask completed, in order
    assert env.unwrapped.teleports == 0
