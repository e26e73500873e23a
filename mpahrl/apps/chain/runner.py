"""One teleport-free episode of a whole task: every subtask run by the policy of its type.

``run_task_episode`` steps a sequential task env (``mpahrl/SetTable-v0``, ``TidyHouse-v0``),
hands each new subtask to the policy of its type (``reset(env)`` then ``act``), and records
per subtask what happened: steps, success, why it ended, whether the hand-off was inside the
live G_r, and the base trajectory. A policy that cannot act (the scripted expert without a
reference path) ends the episode as a planning failure.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np


@dataclass
class SubtaskRecord:
    index: int
    type: str
    name: str
    steps: int = 0
    success: bool = False
    cause: str | None = None
    """Why it ended without success (timeout, force_limit, object_dropped, progressive_check,
    planning_failure, stopped); None when it succeeded or the episode ran out of steps."""
    handoff_in_region: bool = True
    """A manipulation began with the base inside its live G_r (Navigate: True)."""
    has_path: bool = True
    seconds: float = 0.0


@dataclass
class TaskEpisode:
    task: str
    layout: int
    seed: int
    n_subtasks: int
    completed: int
    """Subtasks completed in order (MS-HAB's final pointer)."""
    success: bool
    end_reason: str
    steps: int
    seconds: float
    subtasks: list[SubtaskRecord] = field(default_factory=list)
    base_xy: list[list[float]] = field(default_factory=list)
    """Base (x, y, yaw) every 5 control steps, for the top-down plot."""

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> "TaskEpisode":
        d = dict(d)
        d["subtasks"] = [SubtaskRecord(**s) for s in d["subtasks"]]
        return cls(**d)


def run_task_episode(env, policies: dict, seed: int, max_steps: int | None = None, on_step=None) -> TaskEpisode:
    """Run one episode of ``env`` (a sequential task env, wrapped or not) from ``reset(seed)``;
    ``policies`` maps a subtask type to a Policy; ``on_step(env, info)`` sees every step."""
    from sims.envs.task_env import END_REASONS

    u = env.unwrapped
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed)
    cap = max_steps or u.step_cap
    records: list[SubtaskRecord] = []
    base = []
    pointer, t_sub = -1, time.perf_counter()
    steps = 0
    while True:
        if u.pointer != pointer:  # a new subtask: its policy takes over
            if records:
                records[-1].seconds = time.perf_counter() - t_sub
                records[-1].success = True
            pointer, t_sub = u.pointer, time.perf_counter()
            if pointer >= len(u.chain):
                break
            rec = SubtaskRecord(
                pointer,
                u.sub.type,
                u.current,
                handoff_in_region=bool(u._handoff_in_region[0]),
                has_path=u.reference_path(0) is not None,
            )
            records.append(rec)
            policy = policies[u.sub.type]
            try:
                policy.reset(env)
            except RuntimeError:  # the policy needs zeta and planning found none
                u.stop("planning_failure")
                break
        if steps % 5 == 0:
            base.append([round(float(v), 4) for v in u.agent.robot.get_qpos()[0, :3].tolist()])
        obs, _, term, trunc, info = env.step(policy.act(obs, env))
        steps += 1
        records[-1].steps += 1
        if on_step is not None:
            on_step(env, info)
        if bool(term[0]) or bool(trunc[0]) or steps >= cap:
            if u.pointer != pointer and u.pointer >= len(u.chain):
                records[-1].success = True
            break
    if records and u.end_reason not in (None, "success"):
        records[-1].cause = u.end_reason
    if records:
        records[-1].seconds = records[-1].seconds or time.perf_counter() - t_sub
    reason = u.end_reason or ("timeout" if steps >= cap else "stopped")
    assert reason in END_REASONS
    return TaskEpisode(
        u.task_name,
        u.layout_index,
        int(seed),
        len(u.chain),
        int(min(u.pointer, len(u.chain))),
        reason == "success",
        reason,
        steps,
        time.perf_counter() - t0,
        records,
        base,
    )


def expert_policies(env) -> dict:
    """The scripted expert for every subtask type (one instance: it resets per subtask)."""
    from sims.envs.scripted_expert import ScriptedExpert

    expert = ScriptedExpert(env.unwrapped.fetch_spec)
    return {t: expert for t in ("navigate", "pick", "place", "open", "close")}


def base_trajectory(ep: TaskEpisode) -> np.ndarray:
    return np.asarray(ep.base_xy, dtype=np.float64).reshape(-1, 3)
