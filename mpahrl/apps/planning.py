"""``mpahrl plan`` (one reference path, with statistics, a PNG and an interactive HTML page)
and ``mpahrl build-paths`` / tools/build_reference_paths.py (reference paths for a spawn set,
offline: one worker process per layout, resumable, atomic, hash-checked)."""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mpahrl.geometry import wrap_angle

from sims.scenes.path_cache import StalePathError, check_path_meta, path_file


def open_context(layout: int, task: str, meshcat=None):
    """(env, SubtaskContext) of an embedded layout and task."""
    from mpahrl.apps.scenes import layouts_from_args, open_apartment_env
    from sims.scenes.subtask_context import SubtaskContext

    layouts_from_args(layout, False)
    env = open_apartment_env(layout)
    u = env.unwrapped
    ctx = SubtaskContext.from_scene(u.scene.sub_scenes[0], u.agent.robot._objs[0], layout, task, meshcat=meshcat)
    return env, ctx.bind_sim(env)


def run_plan(layout: int, task: str, subtask: str, init: str, seed: int, cfg, out: Path | None, as_json: bool) -> int:
    meshcat = None
    if out is not None:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
    env, ctx = open_context(layout, task, meshcat)
    try:
        sub = ctx.resolve(subtask)
        region = ctx.region(sub)
        from sims.scenes.spawn_sets import spawn_seed

        (spawn,) = ctx.spawns(
            sub, init, 1, np.random.default_rng(spawn_seed(layout, task, sub.index, init, seed)), region
        )
        result, goals = ctx.plan(sub, spawn, region, cfg)
        report = {
            "problem": ctx.problem_name(sub),
            "init": init,
            "spawn": [float(v) for v in spawn],
            "ok": result.ok,
            "goals": goals,
            "planner": cfg.planner,
            "stats": result.stats.to_dict(),
        }
        if result.ok:
            bearing = math.atan2(sub.target.target.position[1] - spawn[1], sub.target.target.position[0] - spawn[0])
            report.update(
                n_waypoints=len(result.waypoints),
                path_length=result.length,
                length_ratio=result.length / max(result.stats.straight_length, 1e-9),
                start_facing_error_deg=math.degrees(abs(wrap_angle(float(spawn[2] - bearing)))),
            )
        else:
            report.update(reason=result.reason, message=result.message)
        if out is not None and result.ok:
            from mpahrl.planning.plot import save_path_html, save_path_png
            from sims.scenes.map_plot import draw_layout

            out.mkdir(parents=True, exist_ok=True)
            stem = out / f"layout{layout:02d}_{task}_{sub.index:02d}_{sub.type}_{init}"
            result.save(stem.with_suffix(".npz"), {"spawn": report["spawn"], "init": init})
            save_path_png(
                result,
                stem.with_suffix(".png"),
                lambda ax: draw_layout(ax, ctx.layout, navigable=False, labels=False),
                region,
                f"{report['problem']} ({init}): {result.stats.total_s * 1e3:.0f} ms, L = {result.length:.2f}",
            )
            with ctx.carrying(sub, result.start, None):  # the held object, attached as the plan had it
                save_path_html(ctx.twin, meshcat, result, stem.with_suffix(".html"))
            report["files"] = [str(stem.with_suffix(s)) for s in (".npz", ".png", ".html")]
        if as_json:
            print(json.dumps(report, default=float))
        else:
            _print_report(report)
        return 0 if result.ok else 1
    finally:
        env.close()


def _print_report(r: dict) -> None:
    st = r["stats"]
    print(f"{r['problem']} ({r['init']}), planner {r['planner']}: {'ok' if r['ok'] else 'FAILED: ' + r['reason']}")
    if r["ok"]:
        print(
            f"  path: {r['n_waypoints']} waypoints, length {r['path_length']:.3f} (x{r['length_ratio']:.2f} the straight line)"
        )
    else:
        print(f"  {r['message']}")
    print(
        f"  time {st['total_s'] * 1e3:.1f} ms (select {st['select_s'] * 1e3:.1f}, base {st['base_s'] * 1e3:.1f}, "
        f"arm {st['arm_s'] * 1e3:.1f}, verify {st['verify_s'] * 1e3:.1f}); Drake checks {st['checks']} "
        f"(+{st['prefilter_free']} proven free in 2-D), verification checks {st['verify_checks']}"
    )
    for f in r.get("files", []):
        print(f"  wrote {f}")


# --- offline reference paths -------------------------------------------------------------------
@dataclass(frozen=True)
class PathJob:
    layout: int
    tasks: tuple[str, ...]
    inits: tuple[str, ...]
    per: int
    out: str
    cfg: dict
    seed: int = 0
    subtasks: tuple[str, ...] | None = None
    spawn_dir: str | None = None


@dataclass
class PathJobResult:
    layout: int
    built: int = 0
    skipped: int = 0
    failed: list[str] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)


def build_layout_paths(job: PathJob) -> PathJobResult:
    """Plan (or skip) every path of one layout; runs in a worker process."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from mpahrl import atomic_io
    from mpahrl.planning.config import PlannerConfig
    from mpahrl.planning.reference_path import PlanningError, ReferencePath
    from mpahrl.region_goal.storage import robot_model_hash
    from sims.scenes.spawn_sets import load_or_build_spawns
    from sims.scenes.spawns import SpawnError, check_init_mode

    cfg = PlannerConfig.from_dict(job.cfg)
    res = PathJobResult(job.layout)
    robot_hash = robot_model_hash()
    for task in job.tasks:
        env, ctx = open_context(job.layout, task)
        try:
            names = job.subtasks or [str(i) for i in range(len(ctx.task.subtasks))]
            for name in names:
                sub = ctx.resolve(name)
                for init in job.inits:
                    try:
                        check_init_mode(init, sub.type, sub.articulation)
                    except SpawnError:
                        continue  # door_compartment applies to Close of the fridge only
                    region = ctx.region(sub)
                    try:
                        spawns = load_or_build_spawns(ctx, sub, init, job.per, region, job.spawn_dir, job.seed)
                    except SpawnError as e:
                        res.failed.append(f"layout{job.layout:02d}/{task}/{sub.index}/{init}: {e}")
                        continue
                    ctx.set_state(sub)
                    scene_hash, region_hash = ctx.twin.scene_fingerprint(), region.digest()
                    for k, spawn in enumerate(spawns):
                        f = path_file(Path(job.out), job.layout, task, sub, init, k)
                        fail_f = f.with_suffix(".failed.json")
                        if f.is_file() or fail_f.is_file():
                            try:
                                meta = ReferencePath.load(f).meta if f.is_file() else json.loads(fail_f.read_text())
                                check_path_meta(
                                    meta, robot_hash, scene_hash, spawn, ctx.goal_rules(sub), region_hash, f
                                )
                                res.skipped += 1
                                continue
                            except (StalePathError, PlanningError, ValueError, OSError):
                                pass  # replan below
                        t0 = time.perf_counter()
                        r, goals = ctx.plan(sub, spawn, region, cfg)
                        res.seconds.append(time.perf_counter() - t0)
                        meta = {
                            "robot_hash": robot_hash,
                            "scene_hash": scene_hash,
                            "region_hash": region_hash,
                            "spawn": [float(v) for v in spawn],
                            "init": init,
                            "layout": job.layout,
                            "task": task,
                            "subtask_index": sub.index,
                            "subtask": sub.type,
                            "goals": goals,
                        }
                        if r.ok:
                            r.save(f, meta)
                            fail_f.unlink(missing_ok=True)
                            res.built += 1
                        else:
                            atomic_io.write_json(fail_f, {**meta, "reason": r.reason, "message": r.message})
                            res.failed.append(f"{f}: {r.reason}")
        finally:
            env.close()
    return res


def build_paths(
    layouts: list[int],
    tasks: tuple[str, ...],
    inits: tuple[str, ...],
    per: int,
    out: Path,
    cfg,
    jobs: int = 1,
    subtasks: tuple[str, ...] | None = None,
    progress: bool = True,
    seed: int = 0,
    ray_address: str | None = None,
) -> list[PathJobResult]:
    from mpahrl.apps.jobs import run_layout_jobs
    from mpahrl.atomic_io import remove_partials

    if Path(out).is_dir():
        remove_partials(out)
    work = [PathJob(l, tasks, inits, per, str(out), cfg.to_dict(), seed, subtasks) for l in layouts]
    return run_layout_jobs(build_layout_paths, work, jobs, "build-paths", progress, ray_address)


def build_spawn_sets(
    layouts: list[int],
    tasks: tuple[str, ...],
    inits: tuple[str, ...],
    n: int,
    out: Path | None,
    seed: int = 0,
    progress: bool = True,
) -> tuple[int, list[str]]:
    """Draw (or keep, when current) the spawn set of every subtask and init mode; returns
    (number of sets, problems)."""
    from tqdm import tqdm

    from sims.scenes.spawn_sets import load_or_build_spawns
    from sims.scenes.spawns import SpawnError, check_init_mode

    count, problems = 0, []
    bar = tqdm(total=len(layouts) * len(tasks), desc="build-spawns", unit="task", disable=not progress)
    for layout in layouts:
        for task in tasks:
            env, ctx = open_context(layout, task)
            try:
                for i in range(len(ctx.task.subtasks)):
                    sub = ctx.resolve(i)
                    for init in inits:
                        try:
                            check_init_mode(init, sub.type, sub.articulation)
                        except SpawnError:
                            continue
                        try:
                            load_or_build_spawns(ctx, sub, init, n, ctx.region(sub), out, seed)
                            count += 1
                        except SpawnError as e:
                            problems.append(f"layout{layout:02d}/{task}/{i:02d}_{sub.type}/{init}: {e}")
            finally:
                env.close()
            bar.update()
    bar.close()
    return count, problems
