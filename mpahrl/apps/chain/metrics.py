"""Metrics of whole-task episodes (records of mpahrl.apps.chain.runner), as MS-HAB reports
them and beyond: the progressive completion rate per subtask index (the share of episodes
whose pointer passed it: MS-HAB's final pointer without recovery, the furthest pointer with it,
see TaskEpisode.completed), full-task success, the failure breakdown by subtask and cause,
the conditional success of each subtask given that it was reached (their product is the
chained rate), and seconds per episode."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np


def summarize(episodes: list[dict], isolated: list[dict] | None = None) -> dict:
    """The metrics of ``episodes``; with ``isolated`` (records of each subtask run alone: layout,
    index, success_once) also each subtask's isolated success and their running product, the
    chained rate one would predict from isolated evaluations."""
    if not episodes:
        raise ValueError("no episodes to summarize")
    n = len(episodes)
    n_sub = episodes[0]["n_subtasks"]
    names = _subtask_names(episodes, n_sub)
    completed = np.array([e["completed"] for e in episodes])
    without = np.array([e.get("completed_without_recovery", e["completed"]) for e in episodes])
    progressive = [float(np.mean(completed > i)) for i in range(n_sub)]
    reached = [int(np.sum(completed >= i)) for i in range(n_sub)]
    conditional = [float(np.sum(completed > i) / reached[i]) if reached[i] else None for i in range(n_sub)]
    failures: Counter = Counter()
    causes: Counter = Counter()
    outside = 0
    for e in episodes:
        if e["success"]:
            continue
        last = e["subtasks"][-1] if e["subtasks"] else None
        cause = (last or {}).get("cause") or e["end_reason"]
        if last is not None and not last.get("handoff_in_region", True):
            outside += 1
            cause = f"handoff_outside_region/{cause}"
        causes[cause] += 1
        where = last["name"] if last is not None else "reset"
        failures[f"{where}: {cause}"] += 1
    iso = {}
    if isolated:
        rate = [float(np.mean([r["success_once"] for r in isolated if r["index"] == i])) for i in range(n_sub)]
        iso = {
            "isolated_success": rate,
            "isolated_product": [float(v) for v in np.cumprod(rate)],
            "isolated_episodes_per_subtask": int(sum(r["episodes"] for r in isolated if r["index"] == 0)),
        }
    return {
        **iso,
        "task": episodes[0]["task"],
        "episodes": n,
        "layouts": sorted({e["layout"] for e in episodes}),
        "task_success": float(np.mean([e["success"] for e in episodes])),
        "mean_completed": float(completed.mean()),
        "progressive_completion": progressive,
        "subtasks": names,
        "conditional_success": conditional,
        "failure_causes": dict(causes.most_common()),
        "failures_by_subtask": dict(failures.most_common()),
        "handoffs_outside_region": outside,
        "retries_per_episode": float(np.mean([e.get("retries", 0) for e in episodes])),
        "recovered_failures": dict(
            Counter(
                s["cause"]
                for e in episodes
                for s in e["subtasks"][:-1]  # an attempt that failed and was retried
                if s.get("cause")
            ).most_common()
        ),
        "task_success_without_recovery": float(np.mean(without >= n_sub)),
        "progressive_completion_without_recovery": [float(np.mean(without > i)) for i in range(n_sub)],
        "seconds_per_episode": float(np.mean([e["seconds"] for e in episodes])),
        "steps_per_episode": float(np.mean([e["steps"] for e in episodes])),
    }


GEOMETRY = ("region_xy", "zeta_xy", "base")
"""Per-subtask fields of an episode record that only the pictures need."""


def compact(ep: dict) -> dict:
    """``ep`` without the geometry of its subtasks (what a results table needs)."""
    return {**ep, "subtasks": [{k: v for k, v in s.items() if k not in GEOMETRY} for s in ep["subtasks"]]}


def _subtask_names(episodes: list[dict], n_sub: int) -> list[str]:
    named = [tuple(e["names"]) for e in episodes if e.get("names")]
    if named and len(set(named)) == 1:
        return list(named[0])
    if named:  # layouts move other objects at the same index: the type only
        return [n.split("(")[0] for n in named[0]]
    names = [f"{i}" for i in range(n_sub)]
    for e in episodes:
        for s in e["subtasks"]:
            names[s["index"]] = s["name"]
    return names


def write_plots(episodes: list[dict], metrics: dict, out: Path | str) -> Path:
    """``<out>/progressive.png``: the progressive completion rate per subtask index."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mpahrl.atomic_io import save_figure

    rate = metrics["progressive_completion"]
    fig, ax = plt.subplots(figsize=(max(6, 0.45 * len(rate)), 3.6))
    x = np.arange(len(rate))
    ax.plot(x, rate, "o-", label=f"chained ({metrics['episodes']} episodes)")
    if "isolated_product" in metrics:
        ax.plot(x, metrics["isolated_product"], "^:", label="product of isolated subtask rates")
    if metrics["retries_per_episode"] > 0:
        ax.plot(
            x, metrics["progressive_completion_without_recovery"], "s--", label="before the first failure (no recovery)"
        )
    ax.set_xticks(x, metrics["subtasks"], rotation=60, ha="right", fontsize=7)
    ax.set_ylim(-0.02, 1.02)
    ax.set_ylabel("progressive completion")
    ax.set_title(f"{metrics['task']}: task success {metrics['task_success']:.2f}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(out) / "progressive.png"
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def plot_episode(ep: dict, layout, path: Path | str) -> Path:
    """Top-down picture of one episode: the layout, each subtask's live G_r cells and zeta, and
    the base trajectory coloured by subtask."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mpahrl.atomic_io import save_figure
    from sims.scenes.map_plot import draw_layout

    W, H = layout.size
    fig, ax = plt.subplots(figsize=(W * 1.1, H * 1.1))
    draw_layout(ax, layout, navigable=False, labels=True)
    colors = plt.cm.tab20(np.linspace(0, 1, max(2, ep["n_subtasks"])))
    prev = None
    for s in ep["subtasks"]:
        c = colors[s["index"] % len(colors)]
        if s["region_xy"] and s["region_xy"] != prev:  # a Navigate's G_r is its manipulation's: drawn once
            r = np.asarray(s["region_xy"])
            ax.scatter(r[:, 0], r[:, 1], s=3, color=c, alpha=0.25, lw=0)
        prev = s["region_xy"]
        if s["zeta_xy"]:
            z = np.asarray(s["zeta_xy"])
            ax.plot(z[:, 0], z[:, 1], "--", color=c, lw=0.8)
        seg = np.asarray(s["base"], dtype=float).reshape(-1, 3)
        if len(seg):
            ax.plot(seg[:, 0], seg[:, 1], "-", color=c, lw=2, label=s["name"] + ("" if s["success"] else " (failed)"))
    ax.set_xlim(0, W)
    ax.set_ylim(0, H)
    ax.set_aspect("equal")
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.set_title(
        f"{ep['task']} layout {ep['layout']} seed {ep['seed']}: {ep['completed']}/{ep['n_subtasks']} ({ep['end_reason']})"
    )
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return Path(path)
