"""``mpahrl build-regions`` / tools/build_region_goals.py: build every region-goal map of a set
of layouts and tasks, in parallel local processes (or on a Ray cluster), resumable and atomic.

One map per (layout, task, subtask, target) at
``<out>/layoutNN/<task>/<subtask index>_<type>_<target>.npz`` (+ ``.png``). A map that exists
and matches the current robot model and scene state is skipped; anything else is (re)built
and written atomically, so a killed build leaves only complete maps and resumes where it stopped.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class BuildJob:
    layout: int
    tasks: tuple[str, ...]
    out: str
    png: bool = True
    only: str | None = None
    force: bool = False


@dataclass
class BuildResult:
    layout: int
    built: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    empty: list[str] = field(default_factory=list)


def build_layout(job: BuildJob) -> BuildResult:
    """Build (or skip) every map of one layout; runs in a worker process."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from mpahrl.apps.scenes import open_apartment_env
    from mpahrl.region_goal.builder import RegionBuildConfig, build_region, target_record
    from mpahrl.region_goal.storage import robot_model_hash, save_region
    from mpahrl.scene.drake_twin import DrakeSceneTwin
    from sims.scenes.layout import make_layout
    from sims.scenes.region_cache import REGION_MAPS, map_path, region_key, region_loader
    from sims.scenes.subtask_context import SubtaskContext
    from sims.scenes.subtask_targets import reset_state, subtask_targets
    from sims.scenes.task_gen import load_embedded_task

    res = BuildResult(job.layout)
    L = make_layout(job.layout)
    env = open_apartment_env(job.layout)
    try:
        u = env.unwrapped
        twin = DrakeSceneTwin(u.scene.sub_scenes[0], u.agent.robot._objs[0])
        robot_hash = robot_model_hash()
        cfg = RegionBuildConfig()
        for task in job.tasks:
            # the start state each subtask env holds (placed in the simulation, read back)
            ctx = SubtaskContext(job.layout, task, L, load_embedded_task(job.layout, task), twin).bind_sim(env)
            ctx.targets = subtask_targets(twin, L, ctx.task)
            for sub in ctx.targets:
                path = map_path(Path(job.out), job.layout, task, sub)
                label = str(path.relative_to(job.out))
                if job.only and job.only not in label:
                    continue
                ctx.set_state(ctx.resolve(sub.index))
                scene_hash = twin.scene_fingerprint()
                load = region_loader(robot_hash, scene_hash, cfg, target_record(sub.target))
                if not job.force and REGION_MAPS.load_current(path, load) is not None:
                    res.skipped.append(label)
                    continue
                t0 = time.perf_counter()
                region = build_region(twin, sub.target, cfg)
                save_region(path, region, robot_hash, scene_hash, region_key(job.layout, task, sub))
                if job.png:
                    from mpahrl.region_goal.plot import save_region_png
                    from mpahrl.region_goal.ring import select_ring_target
                    from sims.scenes.map_plot import draw_layout

                    ring = select_ring_target(twin, sub.target, twin.spec.rest_qpos[:3], region=region)
                    save_region_png(
                        region,
                        path.with_suffix(".png"),
                        lambda ax: draw_layout(ax, L, navigable=False, labels=False),
                        ring,
                        f"layout {job.layout} {task} #{sub.index} {sub.type} {sub.target.name}: {region.n_poses} poses",
                    )
                res.seconds[label] = time.perf_counter() - t0
                res.built.append(label)
                if region.empty:
                    res.empty.append(f"{label}: {region.reason}")
        reset_state(twin, L)
    finally:
        env.close()
    return res


def build_regions(
    layouts: list[int],
    tasks: tuple[str, ...],
    out: Path,
    jobs: int = 1,
    png: bool = True,
    only: str | None = None,
    force: bool = False,
    progress: bool = True,
    ray_address: str | None = None,
) -> list[BuildResult]:
    """Build every map of ``layouts`` x ``tasks`` under ``out``: ``jobs`` local worker processes,
    or Ray tasks on the cluster at ``ray_address`` (``"local"``: a one-machine Ray instance)."""
    from mpahrl.apps.jobs import run_layout_jobs
    from mpahrl.atomic_io import remove_partials

    if Path(out).is_dir():
        remove_partials(out)  # leftovers of a killed build; complete maps are kept
    work = [BuildJob(l, tasks, str(out), png, only, force) for l in layouts]
    return run_layout_jobs(build_layout, work, jobs, "build-regions", progress, ray_address)
