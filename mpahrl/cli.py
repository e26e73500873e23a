"""The ``mpahrl`` command: one entry point, one subcommand per job.

Any :class:`mpahrl.errors.MpahrlError` ends the command with its message and exit code 2,
never a traceback; a failed check exits 1.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence

from mpahrl.errors import MpahrlError


def _ray_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="run the layouts as Ray tasks (optional extra `.[ray]`): 'local' for a one-machine instance "
        "(--jobs CPUs), 'auto' or ray://host:port for a cluster",
    )


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}") from None
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {v}")
    return v


def _json_object(text: str) -> dict:
    try:
        v = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"not JSON: {e}") from None
    if not isinstance(v, dict):
        raise argparse.ArgumentTypeError("expected a JSON object of keyword arguments")
    return v


def cmd_check_kinematics(args: argparse.Namespace) -> int:
    from mpahrl.consistency.kinematics import KinematicsCheckConfig, check_kinematics
    from mpahrl.robot.drake_fetch import DrakeFetch

    cfg = KinematicsCheckConfig(n=args.n, seed=args.seed, self_collision=not args.no_self_collision)
    drake = DrakeFetch(urdf=args.drake_urdf) if args.drake_urdf else None
    report = check_kinematics(cfg, drake=drake, progress=not args.json and sys.stderr.isatty())
    if args.json:
        print(json.dumps(report.to_dict(), default=float))
    else:
        print(report.to_table())
    return 0 if report.passed else 1


def cmd_demo(args: argparse.Namespace) -> int:
    from mpahrl.apps.demo import DemoConfig, run_demo

    return run_demo(
        DemoConfig(
            out_dir=args.out,
            task=args.task,
            layout=args.layout,
            seed=args.seed,
            recovery=args.recovery,
            n_check=args.n_check,
            max_steps=args.max_steps,
            page_check=not args.no_page_check,
            env=args.env,
        )
    )


def cmd_check_scene(args: argparse.Namespace) -> int:
    from mpahrl.apps.scenes import format_scene_summary, layouts_from_args, run_check_scene

    summary = run_check_scene(
        layouts_from_args(args.layout, args.all), args.n, args.seed, progress=not args.json and sys.stderr.isatty()
    )
    print(json.dumps(summary, default=float) if args.json else format_scene_summary(summary))
    return 0 if summary["passed"] else 1


def cmd_show_scene(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mpahrl.apps.scenes import layouts_from_args, run_show_scene

    (layout,) = layouts_from_args(args.layout, False)
    for p in run_show_scene(layout, Path(args.out), args.camera):
        print(f"wrote {p}")
    return 0


def cmd_build_tasks(args: argparse.Namespace) -> int:
    from mpahrl.apps.scenes import run_build_tasks

    return run_build_tasks(args.check)


def cmd_build_regions(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mpahrl.apps.regions import build_regions

    layouts = _selected_layouts(args)
    results = build_regions(
        layouts,
        tuple(args.tasks),
        Path(args.out),
        args.jobs,
        not args.no_png,
        args.only,
        args.force,
        progress=sys.stderr.isatty(),
        ray_address=args.ray_address,
    )
    built = sum(len(r.built) for r in results)
    skipped = sum(len(r.skipped) for r in results)
    secs = [s for r in results for s in r.seconds.values()]
    print(
        f"built {built} maps, skipped {skipped} valid ones, in {args.out}"
        + (f" (median {sorted(secs)[len(secs) // 2]:.1f} s per map)" if secs else "")
    )
    for r in results:
        for e in r.empty:
            print(f"  empty region: {e}")
    return 0


def _planner_config(args: argparse.Namespace):
    from mpahrl.planning.config import PlannerConfig

    cfg = PlannerConfig.from_yaml(args.config) if args.config else PlannerConfig()
    given = (
        ("planner", args.planner),
        ("check_budget", args.checks),
        ("time_budget", args.budget),
        ("seed", args.seed),
    )
    over = {k: v for k, v in given if v is not None}
    return PlannerConfig.from_dict({**cfg.to_dict(), **over})


def cmd_plan(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mpahrl.apps.planning import run_plan

    return run_plan(
        args.layout,
        args.task,
        args.subtask,
        args.init,
        args.seed or 0,
        _planner_config(args),
        Path(args.out) if args.out else None,
        args.json,
    )


def cmd_build_paths(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mpahrl.apps.planning import build_paths

    layouts = _selected_layouts(args)
    results = build_paths(
        layouts,
        tuple(args.tasks),
        tuple(args.inits),
        args.per,
        Path(args.out),
        _planner_config(args),
        args.jobs,
        tuple(args.subtasks) if args.subtasks else None,
        progress=sys.stderr.isatty(),
        seed=args.seed or 0,
        ray_address=args.ray_address,
    )
    built = sum(r.built for r in results)
    skipped = sum(r.skipped for r in results)
    secs = sorted(s for r in results for s in r.seconds)
    print(
        f"planned {built} paths, skipped {skipped} current ones, in {args.out}"
        + (f" (median {secs[len(secs) // 2] * 1e3:.0f} ms per plan)" if secs else "")
    )
    failed = [f for r in results for f in r.failed]
    for f in failed:
        print(f"  failed: {f}")
    return 0


def cmd_build_spawns(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mpahrl.apps.planning import build_spawn_sets

    layouts = _selected_layouts(args)
    n, problems = build_spawn_sets(
        layouts,
        tuple(args.tasks),
        tuple(args.inits),
        args.n,
        Path(args.out) if args.out else None,
        args.seed,
        progress=sys.stderr.isatty(),
    )
    print(f"{n} spawn sets current" + (f"; {len(problems)} could not be drawn:" if problems else ""))
    for p in problems:
        print(f"  {p}")
    return 0


INIT_CHOICES = ("standard", "challenging", "door_compartment")


def cmd_train(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mpahrl.apps.train.config import load_train_config, resolve_config_path
    from mpahrl.apps.train.run import train
    from mpahrl.errors import ConfigurationError

    progress = sys.stderr.isatty() and not args.no_progress
    if args.resume:
        if args.config or args.overrides:
            raise ConfigurationError("--resume continues a run with its stored config: give no --config or overrides")
        summary = train(
            None, Path(args.resume), resume=True, progress=progress, allow_cache_change=args.allow_cache_change
        )
    else:
        if not args.config:
            raise ConfigurationError("give --config FILE (or a shipped name such as pick_ppo) or --resume RUN_DIR")
        cfg = load_train_config(args.config, args.overrides)
        out = (
            Path(args.out)
            if args.out
            else Path("outputs/runs") / f"{resolve_config_path(args.config).stem}-s{cfg.seed}"
        )
        summary = train(cfg, out, progress=progress)
    print(json.dumps(summary, default=float))
    return 0


def cmd_collect_demos(args: argparse.Namespace) -> int:
    from mpahrl.apps.train.config import load_train_config
    from mpahrl.apps.train.demos import collect_demos

    cfg = load_train_config(args.config, args.overrides)
    res = collect_demos(
        cfg,
        args.out,
        args.episodes,
        successes_only=not args.all_episodes,
        progress=sys.stderr.isatty(),
        action_noise=args.action_noise,
        learner=args.learner,
        beta=args.beta,
        first_seed=args.first_seed,
    )
    print(json.dumps(res))
    return 0


def cmd_dagger(args: argparse.Namespace) -> int:
    import shlex

    from mpahrl.apps.train.config import load_train_config
    from mpahrl.apps.train.dagger import dagger

    cfg = load_train_config(args.config, args.overrides)
    res = dagger(
        cfg,
        args.out,
        rounds=args.rounds,
        episodes=args.episodes,
        beta=args.beta,
        first_demos=args.first_demos,
        action_noise=args.action_noise,
        progress=sys.stderr.isatty(),
        command=" ".join(["mpahrl", *map(shlex.quote, sys.argv[1:])]),
    )
    print(json.dumps({"out": args.out, "rounds": res["rounds"]}, default=float))
    return 0


def cmd_ablate(args: argparse.Namespace) -> int:
    import shlex

    from mpahrl.apps.train.ablate import ablate, load_ablate_config, summarize

    cfg = load_ablate_config(args.config, args.overrides)
    command = " ".join(["mpahrl", *map(shlex.quote, sys.argv[1:])])
    progress = sys.stderr.isatty()
    if args.summarize_only:
        res = summarize(cfg, command)
    else:
        res = ablate(cfg, jobs=args.jobs, ray_address=args.ray_address, progress=progress, command=command)
    print(json.dumps({"results": f"{cfg.results_dir}/{cfg.name}", "groups": list(res["groups"])}))
    return 0


def cmd_evaluate_policy(args: argparse.Namespace) -> int:
    from mpahrl.apps.train.policy_eval import evaluate_checkpoint

    res = evaluate_checkpoint(
        args.checkpoint,
        episodes=args.episodes,
        layouts=args.layouts,
        init=args.init,
        spawn_seed=args.spawn_seed,
        video_dir=args.video,
        videos=args.videos,
        progress=sys.stderr.isatty() and not args.json,
    )
    if args.json:
        print(json.dumps(res, default=float))
    else:
        print(
            f"{res['checkpoint']} (step {res['step']:,}): success_once {res['success_once']:.2f}  "
            f"success_at_end {res['success_at_end']:.2f}  over {res['episodes']} episodes"
        )
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from mpahrl.apps.chain.evaluate import TaskEvalConfig, evaluate_task

    cfg = TaskEvalConfig(
        task=args.task,
        layouts=tuple(args.layouts),
        episodes=args.episodes,
        seed=args.seed,
        policies=args.policies,
        handoff=args.handoff,
        init=args.init,
        workers=args.workers,
        max_steps=args.max_steps,
        env=args.env,
        videos=args.videos,
        recovery=args.recovery,
        teleport=args.teleport,
        isolated=args.isolated,
        out=args.out or f"outputs/evaluate/{args.task}",
    )
    m = evaluate_task(cfg, progress=sys.stderr.isatty())
    if not args.json:
        prog = "  ".join(f"{r:.2f}" for r in m["progressive_completion"])
        print(f"{m['task']}: task success {m['task_success']:.2f} over {m['episodes']} episodes; progressive {prog}")
        print(f"failures: {m['failure_causes']}; results in {cfg.out}")
    else:
        print(json.dumps({k: v for k, v in m.items() if k != "config"}, default=float))
    return 0


def _layout_args(p: argparse.ArgumentParser) -> None:
    """--layout N | --layouts N.. | --all, and --tasks."""
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--layout", type=int)
    g.add_argument("--layouts", type=int, nargs="+")
    g.add_argument("--all", action="store_true")
    p.add_argument("--tasks", nargs="+", default=["tidy_house", "set_table"], choices=["tidy_house", "set_table"])


def _selected_layouts(args: argparse.Namespace) -> list[int]:
    from mpahrl.apps.scenes import layouts_from_args

    if args.layouts is None:
        return layouts_from_args(args.layout, args.all)
    return [l for x in args.layouts for l in layouts_from_args(x, False)]


def _planner_args(p: argparse.ArgumentParser) -> None:
    from mpahrl.planning.config import PLANNERS

    p.add_argument("--planner", choices=PLANNERS, default=None, help="OMPL planner (default: rrtconnect)")
    p.add_argument(
        "--checks", type=int, default=None, help="Drake queries the search may spend (default: PlannerConfig's)"
    )
    p.add_argument(
        "--budget", type=float, default=None, help="wall-clock safety net, seconds per plan (default: PlannerConfig's)"
    )
    p.add_argument("--config", default=None, help="YAML file of PlannerConfig fields")
    p.add_argument("--seed", type=int, default=None)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mpahrl", description="Motion-planning-augmented hierarchical RL for the Fetch.")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "check-kinematics", help="prove Drake and SAPIEN agree on the Fetch (FK, joints, self-collision)"
    )
    p.add_argument("--n", type=_positive_int, default=1000, help="random configurations (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="sampling seed (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--drake-urdf", default=None, help="check this Drake URDF instead of drake_models/fetch/fetch.urdf")
    p.add_argument("--no-self-collision", action="store_true", help="skip the self-collision comparison")
    p.set_defaults(func=cmd_check_kinematics)

    p = sub.add_parser("check-scene", help="prove a scene's Drake twin and SAPIEN agree on robot-scene collisions")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--layout", type=int, help="embedded layout index")
    g.add_argument("--all", action="store_true", help="every embedded layout")
    p.add_argument(
        "--n", type=_positive_int, default=300, help="robot configurations per layout (default: %(default)s)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=cmd_check_scene)

    p = sub.add_parser("show-scene", help="draw a layout's top-down map (and, with --camera, a SAPIEN camera image)")
    p.add_argument("--layout", type=int, required=True)
    p.add_argument("--out", required=True, help="PNG file of the map; the camera image goes to <out>_camera.png")
    p.add_argument("--camera", action="store_true")
    p.set_defaults(func=cmd_show_scene)

    p = sub.add_parser("build-tasks", help="(re)write the task files of the embedded layouts")
    p.add_argument("--check", action="store_true", help="only check the committed files are current")
    p.set_defaults(func=cmd_build_tasks)

    p = sub.add_parser("build-regions", help="build region-goal maps G_r offline (parallel, resumable, atomic)")
    _layout_args(p)
    p.add_argument("--out", default="outputs/region_maps")
    p.add_argument("--jobs", type=_positive_int, default=1, help="worker processes (one layout each)")
    _ray_arg(p)
    p.add_argument("--no-png", action="store_true")
    p.add_argument("--only", default=None, help="only maps whose path contains this text")
    p.add_argument("--force", action="store_true", help="rebuild valid maps too")
    p.set_defaults(func=cmd_build_regions)

    p = sub.add_parser("plan", help="plan one reference path zeta (statistics, PNG and 3-D HTML with --out)")
    p.add_argument("--layout", type=int, required=True)
    p.add_argument("--task", choices=["tidy_house", "set_table"], default="set_table")
    p.add_argument("--subtask", required=True, help="chain index (e.g. 3) or type[:k] (e.g. pick, open:1)")
    p.add_argument("--init", choices=INIT_CHOICES, default="standard")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="folder for the path (.npz), picture (.png) and 3-D page (.html)")
    _planner_args(p)
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("build-paths", help="plan reference paths for a spawn set offline (parallel, resumable, atomic)")
    _layout_args(p)
    p.add_argument("--subtasks", nargs="+", default=None, help="only these (chain index or type[:k]); default: all")
    p.add_argument("--inits", nargs="+", default=list(INIT_CHOICES), choices=INIT_CHOICES)
    p.add_argument("--per", type=_positive_int, default=8, help="spawns per (subtask, init mode)")
    p.add_argument("--out", default="outputs/reference_paths")
    p.add_argument("--jobs", type=_positive_int, default=1, help="worker processes (one layout each)")
    _ray_arg(p)
    _planner_args(p)
    p.set_defaults(func=cmd_build_paths)

    p = sub.add_parser("build-spawns", help="draw and store the validated spawn sets of the subtask envs")
    _layout_args(p)
    p.add_argument("--inits", nargs="+", default=list(INIT_CHOICES), choices=INIT_CHOICES)
    p.add_argument(
        "--n", type=_positive_int, default=64, help="spawns per set (the envs' n_spawns; default: %(default)s)"
    )
    p.add_argument("--out", default=None, help="folder (default: outputs/spawns or $MPAHRL_SPAWN_DIR)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_build_spawns)

    p = sub.add_parser("train", help="train a subtask policy with SB3 PPO / SAC (resumable, TensorBoard, checkpoints)")
    p.add_argument("--config", default=None, help="YAML file or shipped name (pick_ppo, navigate_sac, ...)")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="dotted overrides, e.g. ppo.n_steps=512 seed=1")
    p.add_argument("--out", default=None, help="run folder (default: outputs/runs/<config>-s<seed>)")
    p.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue a run after an interruption")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--allow-cache-change",
        action="store_true",
        help="resume although a region map or spawn set changed since the checkpoint (another episode distribution)",
    )
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "ablate", help="run a grid of training runs (arms x inits x warm starts x seeds) and summarise it"
    )
    p.add_argument("--config", required=True, help="experiment YAML (schema: mpahrl.apps.train.ablate.AblateConfig)")
    p.add_argument("overrides", nargs="*", metavar="key=value")
    p.add_argument("--jobs", type=_positive_int, default=1, help="cells at once (each uses its config's n_envs cores)")
    _ray_arg(p)
    p.add_argument("--summarize-only", action="store_true", help="only rewrite the results from the cells' runs")
    p.set_defaults(func=cmd_ablate)

    p = sub.add_parser(
        "collect-demos", help="record scripted-expert demonstrations of a training env (ManiSkill h5 + json)"
    )
    p.add_argument("--config", required=True, help="the training config whose env the demos are for")
    p.add_argument("overrides", nargs="*", metavar="key=value")
    p.add_argument("--episodes", type=_positive_int, default=50, help="episodes per training layout")
    p.add_argument("--out", required=True, help="demo folder (then: demos.path=<out> in the training config)")
    p.add_argument("--all-episodes", action="store_true", help="keep failed episodes too")
    p.add_argument(
        "--action-noise",
        type=_fraction,
        default=0.0,
        help="DART: execute the expert's actions with Gaussian noise of this std (a fraction of each action's "
        "half range) and clone its clean actions (default: %(default)s, no noise)",
    )
    p.add_argument(
        "--learner",
        default=None,
        metavar="CHECKPOINT",
        help="DAgger: this checkpoint's policy acts with probability 1 - --beta at each step, the expert labels "
        "every state; every episode is kept",
    )
    p.add_argument("--beta", type=_fraction, default=0.0, help="with --learner: the expert's share of the steps")
    p.add_argument("--first-seed", type=int, default=0, help="reset seeds start here (default: %(default)s)")
    p.set_defaults(func=cmd_collect_demos)

    p = sub.add_parser(
        "dagger", help="behaviour cloning with the expert relabelling the cloned policy's own states, round by round"
    )
    p.add_argument("--config", required=True, help="the training config (its demos.bc_* fields shape each fit)")
    p.add_argument("overrides", nargs="*", metavar="key=value")
    p.add_argument("--out", required=True, help="folder of the rounds (a killed run resumes here)")
    p.add_argument("--rounds", type=int, default=3, help="rounds after the expert's round 0 (default: %(default)s)")
    p.add_argument("--episodes", type=_positive_int, default=32, help="episodes per training layout and round")
    p.add_argument(
        "--beta", type=float, default=0.5, help="round k executes the expert at beta**k of the steps (default: 0.5)"
    )
    p.add_argument("--first-demos", default=None, metavar="DIR", help="round 0's demos (default: collected here)")
    p.add_argument(
        "--action-noise", type=_fraction, default=0.0, help="DART noise executed in every collection (default: 0)"
    )
    p.set_defaults(func=cmd_dagger)

    p = sub.add_parser("evaluate-policy", help="evaluate a trained checkpoint on held-out spawns of the val layouts")
    p.add_argument("--checkpoint", required=True, help="a checkpoint folder or a run folder (its best checkpoint)")
    p.add_argument("--episodes", type=_positive_int, default=20, help="episodes per layout (default: %(default)s)")
    p.add_argument("--layouts", type=int, nargs="+", default=[8, 9])
    p.add_argument("--init", choices=INIT_CHOICES, default=None, help="default: the run's training init")
    p.add_argument("--spawn-seed", type=int, default=None, help="spawn set (default: the run's eval spawn set)")
    p.add_argument("--video", default=None, metavar="DIR", help="write MP4s of the first --videos episodes here")
    p.add_argument("--videos", type=int, default=2)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_evaluate_policy)

    p = sub.add_parser("evaluate", help="run whole tasks teleport-free with per-subtask policies (resumable)")
    p.add_argument("--task", required=True, choices=["set_table", "tidy_house"])
    p.add_argument("--layouts", type=int, nargs="+", default=[8, 9])
    p.add_argument("--episodes", type=_positive_int, default=4, help="episodes per layout (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="first episode seed")
    p.add_argument(
        "--policies",
        default="expert",
        help="expert | TYPE=expert|PATH,... | PATH (a train run/checkpoint); a bare 'expert' covers the rest",
    )
    p.add_argument("--handoff", choices=["region", "point"], default="region", help="Navigate's goal")
    p.add_argument(
        "--init", choices=["standard", "challenging"], default="standard", help="the first Navigate's spawns"
    )
    p.add_argument("--workers", type=_positive_int, default=1, help="parallel episode processes")
    p.add_argument("--max-steps", type=_positive_int, default=None, help="cap on an episode's steps (smoke runs)")
    p.add_argument(
        "--teleport", action="store_true", help="HAB's protocol: no Navigate, the robot is put at the next spawn"
    )
    p.add_argument(
        "--recovery",
        type=int,
        nargs="?",
        const=2,
        default=0,
        metavar="N",
        help="retry a failed subtask from the live state, at most N times each (default N: 2)",
    )
    p.add_argument(
        "--isolated", type=int, default=0, metavar="N", help="also N episodes of each subtask alone per layout"
    )
    p.add_argument("--videos", type=int, default=1, help="MP4s: episodes per layout recorded (default: %(default)s)")
    p.add_argument(
        "--env", type=_json_object, default={}, metavar="JSON", help="more task env kwargs, e.g. '{\"n_spawns\": 16}'"
    )
    p.add_argument("--out", default=None, help="results folder (default: outputs/evaluate/<task>)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser(
        "demo", help="the main job: one whole task, teleport-free, with a checked report page (outputs/demo)"
    )
    p.add_argument("--out", default="outputs/demo", help="output folder (default: %(default)s)")
    p.add_argument("--task", choices=["set_table", "tidy_house"], default="set_table")
    p.add_argument("--layout", type=int, default=0, help="embedded apartment (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--recovery", type=int, default=2, help="retries per failed subtask (default: %(default)s)")
    p.add_argument("--n-check", type=_positive_int, default=200, help="configurations for the kinematics check")
    p.add_argument("--max-steps", type=_positive_int, default=None, help="cap on the episode's control steps")
    p.add_argument("--no-page-check", action="store_true", help="skip the headless-Chromium check of report.html")
    p.add_argument("--env", type=_json_object, default={}, metavar="JSON", help="more task env kwargs")
    p.set_defaults(func=cmd_demo)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except MpahrlError as e:
        print(f"mpahrl {args.command}: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print(f"mpahrl {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
