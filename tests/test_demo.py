"""The scripted Fetch routine really moves the robot as each phase intends."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from mpahrl.apps.demo import Phase, evaluate_routine, phase_action, run_scripted_fetch
from mpahrl.robot.fetch_spec import ACTION_LAYOUT


def test_phase_actions_use_the_layout():
    a = phase_action(Phase("x", 1, {"forward": 0.5, "torso": -1.0, "gripper": 1.0, "wrist_flex_joint": 0.2}))
    assert a[ACTION_LAYOUT.base][0] == 0.5
    assert a[ACTION_LAYOUT.body][ACTION_LAYOUT.body_joints.index("torso_lift_joint")] == -1.0
    assert a[ACTION_LAYOUT.gripper][0] == 1.0
    assert a[ACTION_LAYOUT.arm][ACTION_LAYOUT.arm_joints.index("wrist_flex_joint")] == np.float32(0.2)
    assert np.count_nonzero(a) == 4


def test_scripted_routine_reaches_every_phase_goal():
    log = run_scripted_fetch(steps=180, seed=0, render=False)
    results = evaluate_routine(log)
    assert len(results) == 7
    assert all(r["ok"] for r in results.values()), results


def test_idle_robot_does_not_pass_the_checks():
    """The checks can fail: with every action zero, nothing reaches its minimum."""
    log = run_scripted_fetch(steps=180, seed=0, render=False)
    log["q"] = np.repeat(log["q"][:1], len(log["q"]), axis=0)
    assert not any(r["ok"] for r in evaluate_routine(log).values())


def test_demo_command_writes_its_outputs(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "mpahrl.cli", "demo", "--out", str(tmp_path), "--n-check", "10"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "[demo] PASS" in out.stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["passed"] and summary["kinematics"]["passed"]
    assert summary["scene"]["passed"]
    assert summary["region_goal"]["n_poses"] > 1000
    for name in (
        "scripted_fetch.png",
        "camera.png",
        "layout00.png",
        "layout00_camera.png",
        "layout00_region_drawer.png",
        "layout00_open_path.png",
    ):
        assert (tmp_path / name).stat().st_size > 10_000
