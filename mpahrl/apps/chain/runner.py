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
    planning_failure, stopped, step_cap: the episode's step cap); None when it succeeded."""
    handoff_in_region: bool = True
    """A manipulation began with the base inside its live G_r (Navigate: True)."""
    has_path: bool = True
    seconds: float = 0.0
    region_xy: list[list[float]] = field(default_factory=list)
    """The xy cells of its live G_r (the manipulation's: a Navigate's is the next one's)."""
    zeta_xy: list[list[float]] = field(default_factory=list)
    """The base waypoints of its reference path zeta."""
    base: list[list[float]] = field(default_factory=list)
    """The base pose (x, y, yaw) at its start and every 5 control steps after."""
    attempt: int = 0
    """Retries of this subtask before this attempt (recovery)."""
    planning: str | None = None
    """Why its reference path could not be planned (the planner's reason and message), when
    it ended with planning_failure."""


@dataclass
class TaskEpisode:
    task: str
    layout: int
    seed: int
    n_subtasks: int
    completed: int
    """Subtasks completed in order: the furthest the pointer got. Without recovery that is
    MS-HAB's final pointer; with it, a retry that goes back to the Navigate before a failed
    subtask and fails there does not undo what was completed before the failure (the final
    pointer would read lower than the episode's first failure). A broken progressive check
    does undo a completed Place: then it is the final pointer."""
    success: bool
    end_reason: str
    steps: int
    seconds: float
    subtasks: list[SubtaskRecord] = field(default_factory=list)
    retries: int = 0
    """Retries recovery made (0 without it)."""
    final_pointer: int = 0
    """MS-HAB's final pointer (subtasks completed in order when the episode ended)."""
    completed_without_recovery: int = 0
    """Subtasks completed before the first failure: the episode's result without recovery."""
    names: list[str] = field(default_factory=list)
    """Every subtask of the chain, by index."""
    ideal_grasp_paths: int = 0
    """Hand-offs whose zeta assumed the ideal (upright) grasp: none was found with the real one."""

    def to_json(self) -> dict:
        return asdict(self)


def run_task_episode(env, policies: dict, seed: int, max_steps: int | None = None, on_step=None) -> TaskEpisode:
    """Run one episode of ``env`` (a sequential task env, wrapped or not) from ``reset(seed)``;
    ``policies`` maps a subtask type to a Policy; ``on_step(env, info)`` sees every step. Every
    attempt at a subtask (a retry under recovery too) gets its own record."""
    from sims.envs.task_env import END_REASONS

    u = env.unwrapped
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed)
    cap = max_steps or u.step_cap
    records: list[SubtaskRecord] = []
    n_seen = 0  # subtask starts (u.starts) already recorded
    steps, t_sub, policy, capped = 0, time.perf_counter(), None, False
    while True:
        if len(u.starts) > n_seen:  # new subtask starts (a retry too): the last one's policy takes over
            new, n_seen = u.starts[n_seen:], len(u.starts)
            for k, st in enumerate(new):
                _close_record(records, st, t_sub)
                t_sub = time.perf_counter()
                if k < len(new) - 1:  # done within the step it began (a Navigate already at its goal)
                    s = u.chain[st.index]
                    records.append(SubtaskRecord(st.index, s.type, u.subtask_name(st.index), has_path=False))
                    continue
                zeta = u.reference_path(0)
                records.append(
                    SubtaskRecord(
                        u.pointer,
                        u.sub.type,
                        u.current,
                        handoff_in_region=u.handoff_in_region,
                        has_path=zeta is not None,
                        region_xy=_cells_xy(u.region),
                        zeta_xy=[] if zeta is None else np.round(zeta.waypoints[:, :2], 3).tolist(),
                        attempt=u.attempt,
                    )
                )
            if u.end_reason is not None:  # the hand-off found the subtask cannot be done (an empty live G_r)
                break
            policy = policies[u.sub.type]
            try:
                policy.reset(env)
            except RuntimeError:  # the policy needs zeta and planning found none
                records[-1].planning = u.planning_failure
                if u.stop("planning_failure"):
                    continue  # recovery: retried from the Navigate before it
                break
        if u.pointer >= len(u.chain):
            records[-1].success = True
            break
        if records[-1].steps % 5 == 0:
            records[-1].base.append([round(float(v), 4) for v in u.agent.robot.get_qpos()[0, :3].tolist()])
        obs, _, term, trunc, info = env.step(policy.act(obs, env))
        steps += 1
        records[-1].steps += 1
        if on_step is not None:
            on_step(env, info)
        if bool(term[0]) or bool(trunc[0]) or steps >= cap:
            capped = steps >= cap or bool(trunc[0])  # the runner's cap, or a TimeLimit wrapper's
            if u.pointer >= len(u.chain):
                records[-1].success = True
            break
    for st in u.starts[n_seen:]:  # made in the last step (a retry whose hand-off ended the episode)
        _close_record(records, st, t_sub)
        t_sub = time.perf_counter()
        records.append(SubtaskRecord(st.index, u.chain[st.index].type, u.subtask_name(st.index), has_path=False))
    last = records[-1] if records else None
    if last is not None and not last.success and last.cause is None:
        last.cause = u.end_reason or "step_cap"
    if last is not None and not last.seconds:
        last.seconds = time.perf_counter() - t_sub
    reason = u.end_reason or ("step_cap" if capped else "stopped")
    assert reason in (*END_REASONS, "step_cap")
    first = u.first_failure
    final = int(min(u.pointer, len(u.chain)))
    furthest = max([final] + [st.index for st in u.starts])
    return TaskEpisode(
        u.task_name,
        u.layout_index,
        int(seed),
        len(u.chain),
        final if reason == "progressive_check" else furthest,
        reason == "success",
        reason,
        steps,
        time.perf_counter() - t0,
        records,
        retries=u.retries_used,
        final_pointer=final,
        completed_without_recovery=final if first is None else first[0],
        names=[u.subtask_name(i) for i in range(len(u.chain))],
        ideal_grasp_paths=u.ideal_grasp_paths,
    )


def _close_record(records: list[SubtaskRecord], st, t_sub: float) -> None:
    """The attempt before start ``st`` ended: for ``st.after`` (a retry follows it), else in
    success."""
    if not records:
        return
    last = records[-1]
    last.seconds = time.perf_counter() - t_sub
    if st.after is not None:
        last.cause = st.after
    else:
        last.success = True


def _cells_xy(region, most: int = 600) -> list[list[float]]:
    """The distinct xy cells of ``region``'s members (at most ``most``, evenly thinned)."""
    if region.empty:
        return []
    xy = np.unique(np.round(region.member_poses()[:, :2], 2), axis=0)
    return xy[:: max(1, len(xy) // most)].tolist()


class VideoRecorder:
    """An ``on_step`` hook that streams every ``every``-th rendered frame (the env's human
    render camera) with the current subtask written on it into an MP4 at ``path``; the file
    appears (atomically) at ``close()``."""

    def __init__(self, path, every: int = 4) -> None:
        from pathlib import Path

        self.path, self.every = Path(path), every
        self.tmp = self.path.with_name(f".{self.path.stem}.partial.mp4")  # ffmpeg picks its muxer by the extension
        self.frames, self._n, self._writer = 0, 0, None

    def __call__(self, env, info) -> None:
        import cv2
        import imageio

        self._n += 1
        if self._n % self.every:
            return
        u = env.unwrapped
        img = env.render()
        img = np.ascontiguousarray((img[0] if img.ndim == 4 else img).cpu().numpy() if hasattr(img, "cpu") else img)
        text = f"{u.current}   step {int(u.subtask_steps()[0])}   t {int(u.elapsed_steps[0])}"
        cv2.rectangle(img, (0, 0), (img.shape[1], 30), (0, 0, 0), -1)
        cv2.putText(img, text, (8, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = imageio.get_writer(self.tmp, fps=10, codec="libx264", quality=6, macro_block_size=8)
        self._writer.append_data(img)
        self.frames += 1

    def close(self) -> None:
        import os

        if self._writer is None:
            return
        try:
            self._writer.close()
            os.replace(self.tmp, self.path)
        finally:
            self._writer = None
            self.tmp.unlink(missing_ok=True)


def expert_policies(env) -> dict:
    """The scripted expert for every subtask type (one instance: it resets per subtask)."""
    from sims.policies.expert import ScriptedExpert

    from mpahrl.tasks.schema import SUBTASK_TYPES

    expert = ScriptedExpert(env.unwrapped.fetch_spec)
    return {t: expert for t in SUBTASK_TYPES}
