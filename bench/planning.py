#!/usr/bin/env python
"""Benchmark: reference-path planning (hierarchical base-then-arm, OMPL + Drake) on start/goal
problems across layouts and subtasks, half of them with the challenging start (robot facing
exactly pi away from the target; Close of the fridge: inside the opened door's swept area).

Problems: for each layout and each subtask of SetTable (open/close drawer and fridge, pick
and place bowl and apple, navigate), ``--per`` spawns per init mode. Goals come from the
region maps G_r (cached in outputs/region_maps; built on first use). Live-state problems
(``--live``, e.g. ``set_table:0 tidy_house:0``): a whole task run teleport-free by the scripted
expert on a layout, and every reference path its hand-offs plan (the robot's real
configuration, the grasp it really holds, the objects placed before, its live G_r; the retries'
freed starts too) is also planned by every planner, in the same twin state. Every planner runs
on the same problems, one core, within ``--checks`` Drake queries (PlannerConfig.check_budget
by default) and a ``--budget`` s safety net each.

* ``success_rate``: valid (verified) paths / problems whose start is valid and whose G_r is
  non-empty (the feasible problems);
* ``median_s`` / ``p95_s``: wall time of ``plan`` (target selection, both stages,
  shortcutting and verification), over all feasible problems;
* ``mean_path_length_ratio``: path length / straight-line C-space length start -> goal;
* ``verify_median_s``: time of the fine verification (1 cm / 1 deg);
* ``mean_raw_path_length_ratio``: the same ratio before shortcutting (what shortcutting
  buys), ``simplify_median_s`` its cost, ``share_direct`` the share of plans whose two stages
  were both straight edges.

Last line: one JSON object; the top-level figures are those of the default planner.

    .venv/bin/python bench/planning.py [--json] [--layouts 0 .. 9] [--per 2] [--planners rrtconnect rrtstar]
        [--live set_table:0 tidy_house:1]

A planner may carry PlannerConfig overrides, ``NAME:key=value,key=value`` (e.g.
``rrtconnect:restart_work=0``), to compare settings side by side on the same problems; its
figures are reported under that spec.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def problems_for_layout(layout: int, per: int, seed: int):
    """(context, [(label, init, resolved subtask, problem)]) for one layout."""
    from mpahrl.apps.scenes import open_apartment_env
    from sims.scenes.subtask_context import SubtaskContext

    env = open_apartment_env(layout)
    u = env.unwrapped
    ctx = SubtaskContext.from_scene(u.scene.sub_scenes[0], u.agent.robot._objs[0], layout, "set_table").bind_sim(env)
    out = []
    rng = np.random.default_rng(seed + layout)
    names = ["open", "pick", "place", "close", "open:1", "pick:1", "place:1", "close:1", "navigate", "navigate:3"]
    for name in names:
        sub = ctx.resolve(name)
        region = ctx.region(sub)
        for init in ("standard", "challenging"):
            mode = (
                "door_compartment"
                if init == "challenging" and sub.type == "close" and sub.articulation == "fridge"
                else init
            )
            spawns = ctx.spawns(sub, mode, per, rng, region)
            for p in spawns:
                out.append((f"L{layout}/{name}/{mode}", init, sub, ctx.problem(sub, p, region), region))
    return env, ctx, out


def planner_spec(spec: str) -> dict:
    """PlannerConfig fields of a ``--planners`` entry ``NAME[:key=value,...]`` (values as YAML
    scalars); a malformed entry or an unknown field is a PlannerConfigError naming it."""
    import yaml

    from mpahrl.planning.config import PlannerConfig, PlannerConfigError

    name, _, rest = spec.partition(":")
    fields = {"planner": name}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq:
            raise PlannerConfigError(f"--planners {spec!r}: expected key=value after the planner, got {item!r}")
        fields[key.strip()] = yaml.safe_load(value)
    PlannerConfig.from_dict(fields, f"--planners {spec!r}")  # validates names and values
    return fields


def plan_row(r, dt: float, label: str, init: str, feasible: bool) -> dict:
    """One benchmark row of a plan ``r`` that took ``dt`` s."""
    st = r.stats
    row = {
        "label": label,
        "init": init,
        "ok": r.ok,
        "s": dt,
        "feasible": True,
        "drake_checks": st.checks,
        "prefilter_checks": st.prefilter_free + st.prefilter_blocked,
        "verify_checks": st.verify_checks,
        "search_work": st.search_work,
    }
    if r.ok:
        row.update(
            ratio=r.length / max(r.stats.straight_length, 1e-9),
            verify_s=r.stats.verify_s,
            raw_ratio=r.stats.raw_length / max(r.stats.straight_length, 1e-9),
            simplify_s=r.stats.simplify_s,
            direct=r.stats.base_direct and r.stats.arm_direct,
        )
    else:
        row.update(reason=r.reason)
        row["feasible"] = r.reason not in ("invalid_start",) and feasible
    return row


def live_problems(task: str, layout: int, planners: list[str], per_planner: dict, over: dict, seed: int) -> int:
    """Run ``task`` on ``layout`` with the scripted expert (teleport-free, 2 retries); every
    plan of a hand-off is planned by each of ``planners`` too (the chain goes on with its own
    planner's result). Rows go to ``per_planner``; returns the number of problems."""
    from dataclasses import replace

    from mpahrl.apps.chain.evaluate import TaskEvalConfig, make_task_env
    from mpahrl.apps.chain.runner import expert_policies, run_task_episode
    from sims.scenes.subtask_context import SubtaskContext

    own = SubtaskContext.plan
    count = 0

    def plan_with_each(self, sub, base_pose, region, cfg=None, q_start=None, X_GO=None):
        nonlocal count
        from mpahrl.planning.config import PlannerConfig

        cfg = cfg or PlannerConfig()
        label = f"live/{task}/L{layout}/{sub.index:02d}_{sub.type}"
        first = None
        count += 1
        for name in [cfg.planner] + [p for p in planners if p != cfg.planner]:
            c = replace(cfg, seed=seed + cfg.seed, **{**planner_spec(name), **over})
            t = time.perf_counter()
            res = own(self, sub, base_pose, region, c, q_start, X_GO)
            if name in per_planner:
                per_planner[name].append(plan_row(res[0], time.perf_counter() - t, label, "live", not region.empty))
            first = first or res
        return first

    SubtaskContext.plan = plan_with_each
    try:
        env = make_task_env(TaskEvalConfig(task=task, layouts=(layout,), episodes=1, recovery=2), layout)
        try:
            ep = run_task_episode(env, expert_policies(env), seed)
        finally:
            env.close()
    finally:
        SubtaskContext.plan = own
    print(f"live {task} layout {layout}: {count} problems, chain {ep.completed}/{ep.n_subtasks}", flush=True)
    return count


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="(the last line is JSON in any case)")
    ap.add_argument("--layouts", type=int, nargs="+", default=list(range(10)), help="embedded layouts (all 10)")
    ap.add_argument("--per", type=int, default=2, help="spawns per (subtask, init mode): 400 problems over 10 layouts")
    ap.add_argument("--planners", nargs="+", default=["rrtconnect", "rrtstar", "bitstar", "aorrtc"])
    ap.add_argument("--checks", type=int, default=None, help="Drake queries per plan (PlannerConfig.check_budget)")
    ap.add_argument("--budget", type=float, default=None, help="safety net, s per plan (PlannerConfig.time_budget)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rows", default=None, metavar="FILE", help="also write every plan's row (JSON list per planner)")
    ap.add_argument(
        "--live", nargs="*", default=[], metavar="TASK:LAYOUT", help="live-state problems of whole chains (see above)"
    )
    args = ap.parse_args()
    live = []
    for item in args.live:
        task, _, layout = item.partition(":")
        if task not in ("set_table", "tidy_house") or not layout.isdigit():
            ap.error(f"--live {item!r}: expected TASK:LAYOUT with TASK set_table or tidy_house, e.g. set_table:0")
        live.append((task, int(layout)))
    import torch

    torch.set_num_threads(1)
    from mpahrl.planning.config import PlannerConfig
    from mpahrl.planning.hierarchical import plan

    over = {
        k: v for k, v in (("check_budget", args.checks), ("time_budget", args.budget)) if v is not None
    }  # applied to every plan (a live retry's own, larger budgets included)
    per_planner: dict[str, list[dict]] = {p: [] for p in args.planners}
    specs = {p: planner_spec(p) for p in args.planners}
    n_problems = 0
    for layout in args.layouts:
        t0 = time.perf_counter()
        env, ctx, probs = problems_for_layout(layout, args.per, args.seed)
        print(f"layout {layout}: {len(probs)} problems ready in {time.perf_counter() - t0:.1f} s", flush=True)
        n_problems += len(probs)
        for label, init, sub, prob, region in probs:
            clearance = ctx.clearance(sub)
            for name in args.planners:
                ctx.set_state(sub)
                cfg = PlannerConfig(**{"seed": args.seed, **specs[name], **over})
                t = time.perf_counter()
                r = plan(ctx.twin, prob, cfg, clearance)
                per_planner[name].append(plan_row(r, time.perf_counter() - t, label, init, not region.empty))
        env.close()
        for name in args.planners:
            rows = per_planner[name]
            ok = sum(r["ok"] for r in rows)
            print(f"  {name}: {ok}/{len(rows)} ok so far", flush=True)
    for task, layout in live:
        n_problems += live_problems(task, layout, args.planners, per_planner, over, args.seed)

    summary = {}
    for name, rows in per_planner.items():
        feas = [r for r in rows if r["feasible"]]
        ok = [r for r in feas if r["ok"]]
        times = sorted(r["s"] for r in feas)
        s = {
            "n_problems": len(rows),
            "n_feasible": len(feas),
            "n_challenging": sum(r["init"] == "challenging" for r in rows),
            "success_rate": len(ok) / max(len(feas), 1),
            "median_s": statistics.median(times) if times else None,
            "p95_s": float(np.percentile(times, 95)) if times else None,
            "mean_path_length_ratio": statistics.fmean(r["ratio"] for r in ok) if ok else None,
            "verify_median_s": statistics.median(r["verify_s"] for r in ok) if ok else None,
            "mean_raw_path_length_ratio": statistics.fmean(r["raw_ratio"] for r in ok) if ok else None,
            "simplify_median_s": statistics.median(r["simplify_s"] for r in ok) if ok else None,
            "share_direct": sum(r["direct"] for r in ok) / max(len(ok), 1),
            "failures": sorted({f"{r['label']}: {r['reason']}" for r in feas if not r["ok"]})[:10],
        }
        for init in ("standard", "challenging", "live"):
            sub = [r for r in feas if r["init"] == init]
            s[f"success_rate_{init}"] = sum(r["ok"] for r in sub) / max(len(sub), 1)
            s[f"median_s_{init}"] = statistics.median(r["s"] for r in sub) if sub else None
        summary[name] = s
        print(
            f"{name:12s} success {s['success_rate']:.3f}  median {s['median_s']:.3f} s  p95 {s['p95_s']:.3f} s  "
            f"length ratio {s['mean_path_length_ratio']:.3f}  verify median {s['verify_median_s']:.3f} s",
            flush=True,
        )
    default = PlannerConfig().planner
    top = summary.get(default, next(iter(summary.values())))
    out = {
        "default_planner": default,
        "n_problems": n_problems,
        "budget_s": args.budget or PlannerConfig().time_budget,
        "check_budget": args.checks or PlannerConfig().check_budget,
        **{k: top[k] for k in ("success_rate", "median_s", "p95_s", "mean_path_length_ratio", "verify_median_s")},
        "per_planner": summary,
    }
    if args.rows:
        from mpahrl.atomic_io import write_text

        write_text(args.rows, json.dumps(per_planner, default=float))
    print(json.dumps(out, default=float))


if __name__ == "__main__":
    main()
