"""``mpahrl ablate``: a grid of training runs (arms x inits x warm starts x seeds), run cell by
cell, locally or as Ray tasks, then summarised over seeds.

An experiment file (schema :class:`AblateConfig`) names a base training config and the axes as
lists of dotted overrides. Every cell is one ``mpahrl train`` run in ``<runs>/<cell>/``, started
as its own process (its env workers are children of it), resumed when its folder holds a run
that did not finish, skipped when it finished. ``results/<name>/`` gets ``summary.json``,
``curves.png`` (mean +- std over seeds of eval success_once vs env steps, one line per arm),
``table.md`` (final success, steps to 50 % / 80 %) and ``command.txt``.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mpahrl.atomic_io import save_figure, write_json, write_text
from mpahrl.config_io import load_config
from mpahrl.errors import ConfigurationError, MpahrlError


@dataclass(frozen=True)
class AblateConfig:
    name: str = "ablation"
    base: str = "open_ppo"
    """A shipped training config name or a YAML path."""
    overrides: tuple[str, ...] = ()
    """Applied to every cell (e.g. total_timesteps=2000000)."""
    arms: dict[str, list] = field(
        default_factory=lambda: {"mp": ["env.reward.enabled=true"], "base": ["env.reward.enabled=false"]}
    )
    inits: tuple[str, ...] = ("challenging",)
    warm_starts: dict[str, list] = field(default_factory=lambda: {"scratch": []})
    seeds: tuple[int, ...] = (0, 1, 2)
    runs_dir: str = "outputs/ablate"
    results_dir: str = "results"

    def __post_init__(self):
        if not self.arms or not self.inits or not self.warm_starts or not self.seeds:
            raise ConfigurationError("arms, inits, warm_starts and seeds must each name at least one value")
        for axis in (self.arms, self.warm_starts):
            for k, v in axis.items():
                if not isinstance(v, (list, tuple)) or not all(isinstance(x, str) and "=" in x for x in v):
                    raise ConfigurationError(f"{k!r}: expected a list of key=value overrides, got {v!r}")


@dataclass(frozen=True)
class Cell:
    arm: str
    init: str
    warm: str
    seed: int
    overrides: tuple[str, ...]
    run: str

    @property
    def group(self) -> str:
        return f"{self.init}/{self.warm}"


def cells(cfg: AblateConfig) -> list[Cell]:
    """The grid, seed-major with the arms innermost: cells run in this order, so a grid stopped
    part-way holds whole arm pairs (the same seed, init and warm start in every arm)."""
    out = []
    for seed, warm, init, arm in itertools.product(cfg.seeds, cfg.warm_starts, cfg.inits, cfg.arms):
        name = f"{arm}-{init}-{warm}-s{seed}"
        ov = (*cfg.overrides, *cfg.arms[arm], *cfg.warm_starts[warm], f"env.init={init}", f"seed={seed}")
        out.append(Cell(arm, init, warm, int(seed), tuple(ov), str(Path(cfg.runs_dir) / cfg.name / name)))
    return out


def check_cells(cfg: AblateConfig) -> None:
    """Every cell's config loads (a typo fails before any run starts)."""
    from mpahrl.apps.train.config import load_train_config

    for c in cells(cfg):
        try:
            load_train_config(cfg.base, c.overrides)
        except MpahrlError as e:
            raise ConfigurationError(f"cell {Path(c.run).name}: {e}") from None


def run_cell(job: tuple[str, Cell]) -> dict:
    """One cell as an ``mpahrl train`` process (resumed if it started before); its summary."""
    base, c = job
    run = Path(c.run)
    if (run / "summary.json").is_file():
        return {"cell": run.name, "skipped": True, **json.loads((run / "summary.json").read_text())}
    if (run / "config.yaml").is_file():
        cmd = ["train", "--resume", str(run)]
    else:
        cmd = ["train", "--config", base, "--out", str(run), *c.overrides]
    run.parent.mkdir(parents=True, exist_ok=True)
    with open(run.parent / f"{run.name}.log", "a") as log:
        p = subprocess.run(
            [sys.executable, "-m", "mpahrl.cli", *cmd, "--no-progress"],
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "OMP_NUM_THREADS": "1"},
        )
    if p.returncode != 0:
        raise MpahrlError(f"cell {run.name} failed (exit {p.returncode}); see {run.parent / (run.name + '.log')}")
    return {"cell": run.name, "skipped": False, **json.loads((run / "summary.json").read_text())}


def ablate(
    cfg: AblateConfig, jobs: int = 1, ray_address: str | None = None, progress: bool = True, command: str | None = None
) -> dict:
    from mpahrl.apps.jobs import run_jobs
    from mpahrl.apps.train.config import load_train_config
    from mpahrl.apps.train.envs import prepare_caches

    check_cells(cfg)
    for init in cfg.inits:  # the caches once, before any cell (cells never race to build them)
        prepare_caches(load_train_config(cfg.base, (*cfg.overrides, f"env.init={init}")), progress=progress)
    work = [(cfg.base, c) for c in cells(cfg)]
    run_jobs(run_cell, work, jobs, desc=f"ablate {cfg.name}", progress=progress, ray_address=ray_address, unit="run")
    return summarize(cfg, command)


def _curve(run: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = json.loads((run / "evals.json").read_text())
    return (
        np.array([r["step"] for r in rows]),
        np.array([r["success_once"] for r in rows]),
        np.array([r["success_at_end"] for r in rows]),
    )


def _steps_to(steps: np.ndarray, mean: np.ndarray, level: float) -> int | None:
    hit = np.flatnonzero(mean >= level)
    return int(steps[hit[0]]) if len(hit) else None


def summarize(cfg: AblateConfig, command: str | None = None) -> dict:
    """summary.json, curves.png, table.md from the cells' eval histories (mean +- std over seeds,
    on the eval steps every seed reached)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(cfg.results_dir) / cfg.name
    groups: dict[str, dict[str, list[Cell]]] = {}
    for c in cells(cfg):
        groups.setdefault(c.group, {}).setdefault(c.arm, []).append(c)
    summary: dict = {"name": cfg.name, "base": cfg.base, "overrides": list(cfg.overrides), "groups": {}}
    lines = [
        f"# {cfg.name}",
        "",
        "| init / warm start | arm | seeds | final success_once | final success_at_end | steps to 50 % | steps to 80 % |",
        "|---|---|---|---|---|---|---|",
    ]
    fig, axes = plt.subplots(1, len(groups), figsize=(5.5 * len(groups), 4), squeeze=False)
    for ax, (group, arms) in zip(axes[0], groups.items()):
        summary["groups"][group] = {}
        for arm, cs in arms.items():
            curves = [_curve(Path(c.run)) for c in cs if (Path(c.run) / "evals.json").is_file()]
            if not curves:
                continue
            n = min(len(s) for s, _, _ in curves)
            steps = curves[0][0][:n]
            once = np.stack([o[:n] for _, o, _ in curves])
            end = np.stack([e[:n] for _, _, e in curves])
            mean, std = once.mean(0), once.std(0)
            done = [
                json.loads((Path(c.run) / "summary.json").read_text())
                for c in cs
                if (Path(c.run) / "summary.json").is_file()
            ]
            row = {
                "seeds": len(curves),
                "finished": len(done),
                "steps": steps.tolist(),
                "success_once_mean": mean.tolist(),
                "success_once_std": std.tolist(),
                "success_at_end_mean": end.mean(0).tolist(),
                "final_success_once": [float(o[-1]) for o in once],
                "final_success_at_end": [float(e[-1]) for e in end],
                "steps_to_50": _steps_to(steps, mean, 0.5),
                "steps_to_80": _steps_to(steps, mean, 0.8),
            }
            summary["groups"][group][arm] = row
            fo, fe = np.array(row["final_success_once"]), np.array(row["final_success_at_end"])
            lines.append(
                f"| {group} | {arm} | {len(curves)} | {fo.mean():.2f} ± {fo.std():.2f} | {fe.mean():.2f} ± {fe.std():.2f} "
                f"| {_fmt(row['steps_to_50'])} | {_fmt(row['steps_to_80'])} |"
            )
            ax.plot(steps, mean, label=f"{arm} (n={len(curves)})")
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
        ax.set(title=group, xlabel="env steps", ylabel="eval success_once", ylim=(-0.02, 1.02))
        if ax.lines:
            ax.legend()
        else:  # no cell of this group has evaluated yet (a grid summarised part-way)
            ax.text(0.5, 0.5, "no evaluations yet", ha="center", va="center", transform=ax.transAxes)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    save_figure(fig, out / "curves.png", dpi=110)
    plt.close(fig)
    lines += ["", "Curves: curves.png. Final = the last evaluation every seed reached (held-out spawns, val layouts)."]
    write_text(out / "table.md", "\n".join(lines) + "\n")
    write_json(out / "summary.json", summary)
    if command:
        write_text(out / "command.txt", command + "\n")
    return summary


def _fmt(v: int | None) -> str:
    return "not reached" if v is None else f"{v:,}"


def load_ablate_config(path: str | Path, overrides=()) -> AblateConfig:
    return load_config(AblateConfig, path, overrides)
