"""``mpahrl demo``: the main job on the embedded default.

So far it (1) proves that the Drake and SAPIEN Fetch agree, (2) drives
ManiSkill's Fetch through a short scripted routine with the same 13-D ``pd_joint_delta_pos``
action the RL policies use: lower the torso, drive forward, turn around, raise the torso, reach, open and close
the gripper, checking that each phase did what it should, and (3) builds an embedded
apartment, draws its map and a camera image and checks its Drake twin against SAPIEN, and
(4) builds the region goal G_r of the kitchen drawer's handle with the paper's 16 ring
candidates, and (5) opens the Open-drawer subtask environment from the challenging start:
the reference path zeta is planned at reset and drawn, and R_MP is reported. It writes
plots, images and a JSON summary. Later stages grow this into the long-horizon demo.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mpahrl import atomic_io
from mpahrl.robot.fetch_spec import ACTION_LAYOUT, load_fetch_spec


@dataclass(frozen=True)
class DemoConfig:
    out_dir: Path | str = "outputs/demo"
    n_check: int = 200
    steps: int = 180
    seed: int = 0
    layout: int = 0


@dataclass(frozen=True)
class Phase:
    name: str
    steps: int
    action: dict[str, float]  # joint group -> normalized command


def scripted_phases() -> list[Phase]:
    """The routine, in normalized action units ([-1, 1] per dimension)."""
    return [
        Phase("lower torso", 20, {"torso": -1.0}),
        Phase("drive forward", 40, {"forward": 0.6}),
        Phase("turn around", 40, {"yaw_rate": 0.5}),
        Phase("raise torso", 20, {"torso": 1.0}),
        Phase("reach", 20, {"shoulder_lift_joint": 0.5, "elbow_flex_joint": -0.5}),
        Phase("open gripper", 10, {"gripper": 1.0}),
        Phase("close gripper", 10, {"gripper": -1.0}),
        Phase("settle", 20, {}),
    ]


def phase_action(phase: Phase) -> np.ndarray:
    """Build the 13-D action of a phase from :data:`ACTION_LAYOUT` (no hard-coded indices)."""
    a = np.zeros(ACTION_LAYOUT.dim, dtype=np.float32)
    arm, body, base = ACTION_LAYOUT.arm.start, ACTION_LAYOUT.body.start, ACTION_LAYOUT.base.start
    for key, v in phase.action.items():
        if key in ACTION_LAYOUT.arm_joints:
            a[arm + ACTION_LAYOUT.arm_joints.index(key)] = v
        elif key == "torso":
            a[body + ACTION_LAYOUT.body_joints.index("torso_lift_joint")] = v
        elif key == "gripper":
            a[ACTION_LAYOUT.gripper.start] = v
        elif key == "forward":
            a[base] = v
        elif key == "yaw_rate":
            a[base + 1] = v
        else:
            raise KeyError(key)
    return a


def run_scripted_fetch(steps: int, seed: int, render: bool = True) -> dict:
    """Run the routine in ManiSkill (Empty-v1, Fetch, pd_joint_delta_pos); return the log."""
    import torch
    from mani_skill.utils.sapien_utils import look_at

    from mpahrl.robot.sapien_fetch import make_maniskill_env

    spec = load_fetch_spec()
    env = make_maniskill_env(
        "Empty-v1",
        robot_uids="fetch",
        obs_mode="state",
        control_mode="pd_joint_delta_pos",
        sim_backend="cpu",
        render_mode="rgb_array" if render else None,
        human_render_camera_configs=dict(width=640, height=480, pose=look_at([3.2, -2.2, 2.0], [1.0, 0.0, 0.6])),
    )
    try:
        env.reset(seed=seed)
        env.unwrapped.agent.reset(torch.as_tensor(spec.rest_qpos, dtype=torch.float32)[None])  # rest keyframe
        robot = env.unwrapped.agent.robot
        qs, tcps, names = [], [], []
        tcp_link = env.unwrapped.agent.tcp
        phases = scripted_phases()
        schedule = [(p, phase_action(p)) for p in phases for _ in range(p.steps)][:steps]
        qs.append(robot.get_qpos()[0].numpy().astype(np.float64))
        tcps.append(tcp_link.pose.p[0].numpy().astype(np.float64))
        for phase, action in schedule:
            env.step(action)
            qs.append(robot.get_qpos()[0].numpy().astype(np.float64))
            tcps.append(tcp_link.pose.p[0].numpy().astype(np.float64))
            names.append(phase.name)
        frame = None
        if render:
            img = env.render()
            frame = np.asarray(img[0] if getattr(img, "ndim", 0) == 4 else img)
    finally:
        env.close()
    return {"q": np.stack(qs), "tcp": np.stack(tcps), "phase": names, "frame": frame, "spec": spec}


def evaluate_routine(log: dict) -> dict[str, dict]:
    """What each phase achieved, and whether that is what it was meant to do."""
    spec, q, names = log["spec"], log["q"], log["phase"]
    ix, iy, iyaw = (spec.index(n) for n in ("root_x_axis_joint", "root_y_axis_joint", "root_z_rotation_joint"))
    it, il, igr = (
        spec.index("torso_lift_joint"),
        spec.index("shoulder_lift_joint"),
        spec.index("l_gripper_finger_joint"),
    )

    def span(name):
        idx = [i for i, n in enumerate(names) if n == name]
        return (idx[0], idx[-1] + 1) if idx else None

    out: dict[str, dict] = {}
    checks = {
        "lower torso": (lambda a, b: q[a, it] - q[b, it], 0.25, "torso drop (m)"),
        "raise torso": (lambda a, b: q[b, it] - q[a, it], 0.25, "torso rise (m)"),
        "drive forward": (lambda a, b: float(np.hypot(q[b, ix] - q[a, ix], q[b, iy] - q[a, iy])), 0.8, "distance (m)"),
        "turn around": (lambda a, b: abs(q[b, iyaw] - q[a, iyaw]), 2.5, "yaw change (rad)"),
        "reach": (lambda a, b: q[b, il] - q[a, il], 0.3, "shoulder lift travel (rad)"),
        "open gripper": (lambda a, b: q[b, igr] - q[a, igr], 0.02, "finger opening (m)"),
        "close gripper": (lambda a, b: q[a, igr] - q[b, igr], 0.02, "finger closing (m)"),
    }
    for name, (measure, minimum, what) in checks.items():
        s = span(name)
        if s is None:
            continue
        v = float(measure(*s))
        out[name] = {"measured": v, "minimum": minimum, "what": what, "ok": bool(v >= minimum)}
    return out


def plot_routine(log: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec, q, tcp = log["spec"], log["q"], log["tcp"]
    ix, iy, iyaw = (spec.index(n) for n in ("root_x_axis_joint", "root_y_axis_joint", "root_z_rotation_joint"))
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.5))
    ax0.plot(q[:, ix], q[:, iy], "-", color="tab:blue", label="base")
    ax0.plot(tcp[:, 0], tcp[:, 1], "-", color="tab:orange", label="TCP (gripper_link)")
    for k in range(0, len(q), 20):
        ax0.arrow(
            q[k, ix],
            q[k, iy],
            0.15 * math.cos(q[k, iyaw]),
            0.15 * math.sin(q[k, iyaw]),
            head_width=0.04,
            color="tab:blue",
        )
    ax0.set_aspect("equal")
    ax0.set_xlabel("x (m)")
    ax0.set_ylabel("y (m)")
    ax0.set_title("scripted Fetch: top-down")
    ax0.legend(loc="best")
    t = np.arange(len(q)) / 20.0
    for name in (
        "torso_lift_joint",
        "root_z_rotation_joint",
        "shoulder_lift_joint",
        "elbow_flex_joint",
        "l_gripper_finger_joint",
    ):
        ax1.plot(t, q[:, spec.index(name)], label=name)
    ax1.set_xlabel("time (s)")
    ax1.set_ylabel("position (m or rad)")
    ax1.legend(fontsize=8)
    ax1.set_title("joint positions")
    fig.tight_layout()
    atomic_io.save_figure(fig, path, dpi=110)
    plt.close(fig)


def demo_region_goal(layout: int, png: Path) -> dict:
    """G_r of the drawer handle (SetTable's first Open), from the region cache or built now,
    drawn with the ring candidates."""
    import time

    from mpahrl.apps.planning import open_context
    from mpahrl.region_goal.plot import save_region_png
    from mpahrl.region_goal.ring import select_ring_target
    from sims.scenes.map_plot import draw_layout

    env, ctx = open_context(layout, "set_table")
    try:
        sub = ctx.resolve("open")
        t0 = time.perf_counter()
        region = ctx.region(sub)
        secs = time.perf_counter() - t0
        ctx.set_state(sub)
        start = env.unwrapped.agent.robot.get_qpos()[0].numpy()[:3]
        ring = select_ring_target(ctx.twin, sub.target.target, start, region=region)
        save_region_png(region, png, lambda ax: draw_layout(ax, ctx.layout, navigable=False, labels=False), ring)
    finally:
        env.close()
    return {
        "target": sub.target.target.name,
        "n_poses": region.n_poses,
        "seconds": secs,
        "ring_feasible": sum(c.feasible for c in ring.candidates),
        "best_ring_in_region": None if ring.best is None else ring.best.in_region,
    }


def demo_subtask_env(layout: int, png: Path, steps: int = 40) -> dict:
    """The Open (drawer) subtask env with the challenging start: the reference path zeta
    planned at reset, drawn, and R_MP over a few zero-action steps."""
    import torch

    import sims.envs  # noqa: F401
    from mpahrl.planning.plot import save_path_png
    from mpahrl.robot.sapien_fetch import make_maniskill_env
    from sims.scenes.map_plot import draw_layout

    env = make_maniskill_env(
        "mpahrl/OpenSubtask-v0",
        layout=layout,
        init="challenging",
        obs_mode="state",
        sim_backend="cpu",
        render_backend="none",
        reward_mode="normalized_dense",
    )
    try:
        obs, info = env.reset(seed=0)
        u = env.unwrapped
        path = u.reference_path(0)
        r_mp = []
        for _ in range(steps):
            obs, r, term, trunc, info = env.step(torch.zeros(13))
            r_mp.append(float(info["r_mp"][0]))
        ok = path is not None and bool(torch.isfinite(obs).all())
        if path is not None:
            save_path_png(
                path,
                png,
                lambda ax: draw_layout(ax, u.ctx.layout, navigable=False, labels=False),
                u.region,
                f"Open drawer, challenging start: zeta planned at reset in {path.stats.total_s * 1e3:.0f} ms",
            )
        return {
            "ok": ok,
            "obs_dim": int(obs.shape[-1]),
            "path_length": None if path is None else path.length,
            "plan_ms": None if path is None else path.stats.total_s * 1e3,
            "r_mp_first": r_mp[0],
            "r_mp_last": r_mp[-1],
        }
    finally:
        env.close()


def run_demo(cfg: DemoConfig) -> int:
    from mpahrl.consistency.kinematics import KinematicsCheckConfig, check_kinematics

    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    print(f"[demo] 1/5 kinematics consistency on {cfg.n_check} random configurations", flush=True)
    report = check_kinematics(KinematicsCheckConfig(n=cfg.n_check, seed=cfg.seed), progress=sys.stderr.isatty())
    print(report.to_table(), flush=True)

    print(f"[demo] 2/5 scripted Fetch in ManiSkill ({cfg.steps} control steps at 20 Hz)", flush=True)
    log = run_scripted_fetch(cfg.steps, cfg.seed)
    results = evaluate_routine(log)
    for name, r in results.items():
        print(
            f"  {name:14s} {r['what']:28s} {r['measured']:7.3f}  (need >= {r['minimum']})  {'ok' if r['ok'] else 'FAILED'}"
        )
    plot_routine(log, out / "scripted_fetch.png")
    if log["frame"] is not None:
        import matplotlib.pyplot as plt

        with atomic_io.atomic_path(out / "camera.png") as tmp:
            plt.imsave(tmp, log["frame"], format="png")
    from mpahrl.apps.scenes import format_scene_summary, run_check_scene, run_show_scene

    print(f"[demo] 3/5 embedded apartment layout {cfg.layout}: map, camera image, Drake-twin consistency", flush=True)
    scene_pngs = run_show_scene(cfg.layout, out / f"layout{cfg.layout:02d}.png", camera=True)
    scene = run_check_scene([cfg.layout], cfg.n_check, cfg.seed, progress=False)
    print(format_scene_summary(scene), flush=True)
    print(f"[demo] 4/5 region goal G_r of the kitchen drawer handle (SetTable Open) in layout {cfg.layout}", flush=True)
    region = demo_region_goal(cfg.layout, out / f"layout{cfg.layout:02d}_region_drawer.png")
    print(
        f"  {region['n_poses']} confirmed base poses ({region['seconds']:.1f} s: built, or read from the region cache when current); ring candidates feasible: "
        f"{region['ring_feasible']}/16; best ring pose in G_r: {region['best_ring_in_region']}",
        flush=True,
    )
    print("[demo] 5/5 Open subtask env (drawer, challenging start): reference path planned at reset, R_MP", flush=True)
    sub_env = demo_subtask_env(cfg.layout, out / f"layout{cfg.layout:02d}_open_path.png")
    print(
        f"  zeta: length {sub_env['path_length']:.2f}, planned in {sub_env['plan_ms']:.0f} ms; state obs {sub_env['obs_dim']}-D; "
        f"R_MP standing still: {sub_env['r_mp_first']:.3f} -> {sub_env['r_mp_last']:.3f}",
        flush=True,
    )
    ok = (
        report.passed
        and all(r["ok"] for r in results.values())
        and scene["passed"]
        and region["n_poses"] > 0
        and sub_env["ok"]
    )
    atomic_io.write_json(
        out / "summary.json",
        {
            "kinematics": {k: v for k, v in report.to_dict().items() if k != "disagreements"},
            "routine": results,
            "scene": {k: v for k, v in scene.items() if k != "disagreements"},
            "region_goal": region,
            "subtask_env": sub_env,
            "passed": ok,
        },
    )
    names = ", ".join(
        p.name
        for p in [
            out / "scripted_fetch.png",
            out / "camera.png",
            *scene_pngs,
            out / f"layout{cfg.layout:02d}_region_drawer.png",
            out / f"layout{cfg.layout:02d}_open_path.png",
            out / "summary.json",
        ]
    )
    print(f"[demo] wrote {out}/: {names}", flush=True)
    print("[demo] PASS" if ok else "[demo] FAIL", flush=True)
    return 0 if ok else 1
