"""``mpahrl dagger``: behaviour cloning with the expert relabelling the learner's own states
(DAgger, Ross, Gordon & Bagnell 2011), round by round on one training config.

Round 0 clones the expert's demos (a given folder, or ``episodes`` collected here). Round k
(k >= 1) runs round k-1's cloned policy in the env with the expert in the loop: at each step
the expert acts with probability ``beta ** k``, the learner otherwise, and the expert's choice
is the label (``collect_demos(learner=...)``); BC is then fitted afresh to every round's data
so far. Cloned policies drift into states the expert never visits; this puts those states,
with the expert's answer, into the data. Each round is ``<out>/round_KK/{demos,bc}``; a
killed run resumes at the first incomplete step (a collection by layout, a BC fit anew).
``summary.json`` and ``summary.md`` list, per round, the data and the clone's evaluation (the
config's eval section: held-out spawns of the val layouts).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

from mpahrl.apps.train.config import TrainConfig
from mpahrl.atomic_io import write_json, write_text
from mpahrl.errors import ConfigurationError

PLAN = "dagger.json"


def _round_dir(out: Path, k: int) -> Path:
    return out / f"round_{k:02d}"


def _check_plan(out: Path, plan: dict) -> None:
    """A resumed DAgger run keeps its plan (more rounds may be asked for)."""
    p = out / PLAN
    if p.is_file():
        old = json.loads(p.read_text())
        diff = sorted(k for k in plan if k != "rounds" and old.get(k) != plan[k])
        if diff:
            raise ConfigurationError(f"{out} holds a DAgger run with another {', '.join(diff)}; use another --out")
    write_json(p, plan)


def _bc_config(cfg: TrainConfig, folders: list[str]) -> TrainConfig:
    demos = dataclasses.replace(cfg.demos, path=folders[0], extra_paths=tuple(folders[1:]))
    return dataclasses.replace(cfg, algo="bc", demos=demos)


def _fit(cfg: TrainConfig, folders: list[str], run: Path, progress: bool) -> dict:
    """BC on ``folders``; a run folder without its summary (killed mid-fit) is fitted anew."""
    from mpahrl.apps.train.run import train

    if (run / "summary.json").is_file():
        return json.loads((run / "summary.json").read_text())
    if run.exists():
        shutil.rmtree(run)
    return train(_bc_config(cfg, folders), run, progress=progress)


def _row(k: int, beta: float | None, demos: Path, run: Path, collected: dict | None) -> dict:
    ev = json.loads((run / "evals.json").read_text())[-1]
    row = {
        "round": k,
        "beta": beta,
        "demos": str(demos),
        "bc_run": str(run),
        "success_once": ev["success_once"],
        "success_at_end": ev["success_at_end"],
        "mean_return": ev["mean_return"],
    }
    if collected is not None:
        per = collected["per_layout"].values()
        row["episodes"] = sum(r["attempted"] for r in per)
        row["collect_success_once"] = sum(r.get("success_once", 0) for r in per) / max(row["episodes"], 1)
        row["learner_steps"] = sum(r.get("learner_steps", 0) for r in per)
    return row


def _table(rows: list[dict]) -> str:
    lines = [
        "| round | beta | episodes | success_once while collecting | learner steps | BC success_once | "
        "BC success_at_end | BC mean return |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        fmt = lambda key, f="{:.3f}": "" if r.get(key) is None else f.format(r[key])  # noqa: E731
        lines.append(
            f"| {r['round']} | {fmt('beta', '{:.4g}')} | {fmt('episodes', '{}')} | {fmt('collect_success_once')} | "
            f"{fmt('learner_steps', '{}')} | {r['success_once']:.3f} | {r['success_at_end']:.3f} | "
            f"{r['mean_return']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def dagger(
    cfg: TrainConfig,
    out: Path | str,
    rounds: int,
    episodes: int,
    beta: float = 0.5,
    first_demos: str | Path | None = None,
    action_noise: float = 0.0,
    progress: bool = False,
    command: str = "",
) -> dict:
    """``rounds`` DAgger rounds after round 0 (see the module docstring); ``episodes`` per
    training layout and round; ``action_noise`` is executed in every collection (DART on top).
    Returns the summary (also written to ``<out>/summary.json``)."""
    from mpahrl.apps.train.demos import collect_demos

    if rounds < 0 or episodes < 1:
        raise ConfigurationError(f"dagger needs rounds >= 0 and episodes >= 1, got {rounds} and {episodes}")
    if not 0.0 < beta < 1.0:
        raise ConfigurationError(f"beta must lie in (0, 1) (the expert's share in round k is beta**k), got {beta}")
    if cfg.demos.bc_epochs < 1:
        raise ConfigurationError("dagger fits BC every round: set demos.bc_epochs >= 1")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    first = str(Path(first_demos).resolve()) if first_demos is not None else None
    plan = {"rounds": rounds, "episodes": episodes, "beta": beta, "first_demos": first, "action_noise": action_noise}
    _check_plan(out, plan)
    if command:
        write_text(out / "command.txt", command + "\n")

    rows = []
    folders: list[str] = []
    for k in range(rounds + 1):
        rd = _round_dir(out, k)
        if k == 0 and first is not None:
            demos, collected, b = Path(first), None, None
        else:
            demos = rd / "demos"
            b = None if k == 0 else beta**k
            learner = None if k == 0 else _round_dir(out, k - 1) / "bc"
            collected = collect_demos(
                cfg,
                demos,
                episodes,
                progress=progress,
                action_noise=action_noise,
                learner=learner,
                beta=b or 0.0,
                first_seed=k * episodes,
            )
        folders.append(str(demos))
        run = rd / "bc"
        _fit(cfg, folders, run, progress)
        rows.append(_row(k, b, demos, run, collected))
        summary = {"plan": plan, "command": command, "rounds": rows}
        write_json(out / "summary.json", summary)
        write_text(out / "summary.md", _table(rows))
    return summary
