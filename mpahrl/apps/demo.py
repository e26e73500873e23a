"""``mpahrl demo`` (``make demo``): the main job on the embedded default.

One whole task (SetTable by default) runs teleport-free on an embedded apartment with the
best shipped policy of each subtask type (the scripted expert until learned ones beat it,
see ``best_policies``), recovery on. Before it, the Drake and SAPIEN Fetch are checked to
agree. It writes ``<out>/report.html`` with the episode's video, the progressive completion
plot, the top-down pictures (every live G_r, zeta, the base path), a 3-D page of zeta of the
task's first manipulation and the learning curves of the shipped runs, and checks the page in
headless Chromium. The task's result is reported as measured; the demo passes when
everything ran and the page loads clean.
"""

from __future__ import annotations

import json
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

from mpahrl.paths import REPO_ROOT

RESULTS = REPO_ROOT / "results"
POLICIES_FILE = RESULTS / "policies.json"
"""Shipped learned policies, ``{subtask type: run folder}``, for types where one beats the expert."""


@dataclass(frozen=True)
class DemoConfig:
    out_dir: Path | str = "outputs/demo"
    task: str = "set_table"
    layout: int = 0
    seed: int = 0
    recovery: int = 2
    """Retries per failed subtask (0: none)."""
    n_check: int = 200
    """Configurations of the kinematics consistency check."""
    max_steps: int | None = None
    """Cap on the episode's control steps (default: the task's)."""
    page_check: bool = True
    env: dict = field(default_factory=dict)
    """More keyword arguments of the task env (see TaskEvalConfig.env)."""


def best_policies() -> tuple[str, str]:
    """(policy spec for mpahrl evaluate, what it says in words)."""
    if not POLICIES_FILE.is_file():
        return "expert", "the scripted expert for every subtask (no learned policy beats it yet)"
    shipped = json.loads(POLICIES_FILE.read_text())
    spec = ",".join([f"{t}={REPO_ROOT / p}" for t, p in shipped.items()] + ["expert"])
    return spec, "learned: " + ", ".join(f"{t} ({p})" for t, p in shipped.items()) + "; the scripted expert elsewhere"


def learning_curves(png: Path) -> Path | None:
    """Eval success vs env steps of every shipped run in results/runs (None: there are none)."""
    runs = sorted(p for p in (RESULTS / "runs").glob("*/evals.json"))
    if not runs:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mpahrl.atomic_io import save_figure

    fig, ax = plt.subplots(figsize=(6.5, 3.4))
    for p in runs:
        evals = json.loads(p.read_text())
        ax.plot([e["step"] for e in evals], [e["success_once"] for e in evals], "o-", ms=3, label=p.parent.name)
    ax.set_xlabel("env steps")
    ax.set_ylabel("eval success_once")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, png, dpi=110)
    plt.close(fig)
    return png


def zeta_page(layout: int, task: str, seed: int, out: Path) -> Path | None:
    """The 3-D page (Meshcat's static export) of zeta for the task's first manipulation from a
    standard spawn (None when planning failed)."""
    from mpahrl.apps.planning import run_plan
    from mpahrl.planning.config import PlannerConfig
    from sims.scenes.task_gen import load_embedded_task

    first = next(s.type for s in load_embedded_task(layout, task).subtasks if s.type != "navigate")
    if run_plan(layout, task, first, "standard", seed, PlannerConfig(), out, as_json=False) != 0:
        return None
    pages = sorted(out.glob("*.html"))
    return pages[0] if pages else None


def run_demo(cfg: DemoConfig) -> int:
    from mpahrl import atomic_io
    from mpahrl.apps import report as rp
    from mpahrl.apps.chain.evaluate import TaskEvalConfig, evaluate_task
    from mpahrl.consistency.kinematics import KinematicsCheckConfig, check_kinematics

    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    print(f"[demo] 1/4 kinematics consistency on {cfg.n_check} random configurations", flush=True)
    kin = check_kinematics(KinematicsCheckConfig(n=cfg.n_check, seed=cfg.seed), progress=False)
    print(kin.to_table(), flush=True)

    spec, who = best_policies()
    print(f"[demo] 2/4 {cfg.task} on layout {cfg.layout}, teleport-free; policies: {who}", flush=True)
    episode_dir = out / "episode"
    shutil.rmtree(episode_dir, ignore_errors=True)  # a demo runs its episode, it never resumes one
    ev = TaskEvalConfig(
        task=cfg.task,
        layouts=(cfg.layout,),
        episodes=1,
        seed=cfg.seed,
        policies=spec,
        recovery=cfg.recovery,
        videos=1,
        max_steps=cfg.max_steps,
        out=str(episode_dir),
        env=dict(cfg.env),
    )
    m = evaluate_task(ev, progress=sys.stderr.isatty())
    name = f"layout{cfg.layout:02d}_seed{cfg.seed}"
    ep = json.loads((episode_dir / "episodes" / f"{name}.json").read_text())
    line = (
        f"{ep['completed']}/{ep['n_subtasks']} subtasks, ended by {ep['end_reason']} "
        f"({ep['steps']} control steps, {ep['retries']} retries, {ep['seconds']:.0f} s)"
    )
    print(f"  {line}", flush=True)
    for s in ep["subtasks"]:
        print(f"    {s['name']:24s} {s['steps']:4d} steps  {'ok' if s['success'] else s['cause']}", flush=True)

    print("[demo] 3/4 zeta of the first manipulation (3-D page) and learning curves", flush=True)
    zeta = zeta_page(cfg.layout, cfg.task, cfg.seed, out / "zeta")
    curves = learning_curves(out / "learning_curves.png")

    print("[demo] 4/4 report.html, checked in headless Chromium", flush=True)
    rel = lambda p: str(Path(p).relative_to(out))  # noqa: E731
    sections = [
        ("Episode", f"<p>{line}; policies: {who}.</p>" + rp.video(rel(episode_dir / "videos" / f"{name}.mp4"))),
        ("Progressive completion", rp.img(rel(episode_dir / "progressive.png"), "progressive completion")),
        (
            "Region goals, reference paths and the base path",
            rp.img(rel(episode_dir / "plots" / f"{name}.png"), "top-down episode"),
        ),
        (
            "Subtasks",
            rp.json_block({s["name"]: {k: s[k] for k in ("steps", "success", "cause")} for s in ep["subtasks"]}),
        ),
    ]
    if zeta is not None:
        sections.append(("zeta in 3-D (Meshcat)", f"<iframe src='{rel(zeta)}'></iframe>"))
    if curves is not None:
        sections.append(("Learning curves (results/runs)", rp.img(rel(curves), "learning curves")))
    summary = {
        "task": cfg.task,
        "layout": cfg.layout,
        "seed": cfg.seed,
        "completed": f"{ep['completed']}/{ep['n_subtasks']}",
        "task success": ep["success"],
        "end reason": ep["end_reason"],
        "retries": ep["retries"],
        "completed without recovery": ep["completed_without_recovery"],
        "kinematics check": "passed" if kin.passed else "FAILED",
    }
    page = rp.write_report(out, f"mpahrl demo: {cfg.task}, layout {cfg.layout}", summary, sections)
    check = rp.check_page(page) if cfg.page_check else {"ok": True, "skipped": True}
    print(f"  {page}: {json.dumps(check)}", flush=True)
    ok = kin.passed and check["ok"]
    atomic_io.write_json(
        out / "summary.json",
        {"episode": {k: v for k, v in ep.items() if k != "subtasks"}, "metrics": m, "page": check, "passed": ok},
    )
    print("[demo] PASS" if ok else "[demo] FAIL", flush=True)
    return 0 if ok else 1
