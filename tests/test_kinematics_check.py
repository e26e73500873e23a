"""The consistency checker passes on the real model and catches deliberately broken ones."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from mpahrl.consistency.kinematics import KinematicsCheckConfig, check_kinematics, quat_angle
from mpahrl.robot.drake_fetch import DrakeFetch

MPAHRL = [sys.executable, "-m", "mpahrl.cli"]


def _perturb(model: Path, joint: str, field: str, new: str) -> Path:
    """Rewrite one attribute (origin xyz or axis xyz) of ``joint`` in the copied Drake URDF."""
    urdf = model / "fetch.urdf"
    text = urdf.read_text()
    block = re.search(rf'<joint name="{joint}".*?</joint>', text, re.S)
    assert block, joint
    new_block = re.sub(rf'(<{field}\b[^>]*\bxyz=")[^"]*(")', rf"\g<1>{new}\g<2>", block.group(0), count=1)
    assert new_block != block.group(0)
    urdf.write_text(text.replace(block.group(0), new_block))
    return urdf


def test_checker_passes_on_the_generated_model(drake_fetch, sapien_fetch):
    r = check_kinematics(KinematicsCheckConfig(n=200, seed=1), drake=drake_fetch, sapien=sapien_fetch)
    assert r.passed, r.to_table()
    assert r.max_pos_err_m <= 1e-5 and r.max_rot_err_rad <= 1e-5
    assert r.self_collision_agreement_outside_band == 1.0
    assert r.n_self_colliding_sapien > 0, "the sample must contain self-colliding configurations"
    assert r.n_configs == 200 + sum(v for k, v in r.config_labels.items() if k != "random")


def test_joint_origin_moved_by_1mm_is_caught(model_copy, sapien_fetch):
    urdf = _perturb(model_copy, "elbow_flex_joint", "origin", "0.134 0 0")  # 0.133 -> 0.134
    r = check_kinematics(
        KinematicsCheckConfig(n=20, self_collision=False), drake=DrakeFetch(urdf=urdf), sapien=sapien_fetch
    )
    assert not r.passed
    assert r.max_pos_err_m == pytest.approx(1e-3, rel=0.05)
    kinds = {d.kind for d in r.disagreements}
    assert "fk_position" in kinds
    assert "FAIL" in r.to_table() and "off by 1.000 mm" in r.to_table()


def test_flipped_axis_is_caught(model_copy, sapien_fetch):
    urdf = _perturb(model_copy, "shoulder_lift_joint", "axis", "0 -1 0")
    r = check_kinematics(
        KinematicsCheckConfig(n=20, self_collision=False), drake=DrakeFetch(urdf=urdf), sapien=sapien_fetch
    )
    assert not r.passed
    flagged = {d.detail.split(":")[0] for d in r.disagreements if d.kind == "joint_axis"}
    assert "shoulder_lift_joint" in flagged
    upstream = {
        "root_x_axis_joint",
        "root_y_axis_joint",
        "root_z_rotation_joint",
        "torso_lift_joint",
        "shoulder_pan_joint",
    }
    assert not flagged & upstream  # only the flipped joint and what hangs below it


def test_quat_angle_is_precise_near_zero():
    import numpy as np

    a = np.array([1.0, 0, 0, 0])
    b = np.array([np.cos(5e-7), np.sin(5e-7), 0, 0])  # 1e-6 rad about x
    assert quat_angle(a, b) == pytest.approx(1e-6, rel=1e-6)
    assert quat_angle(a, -a) == 0.0  # q and -q are the same rotation


def test_cli_json_on_1000_configurations():
    """The issue's acceptance command: exits 0 with errors <= 1e-5."""
    out = subprocess.run(
        [*MPAHRL, "check-kinematics", "--n", "1000", "--json"], capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    data = json.loads(out.stdout.strip().splitlines()[-1])
    for key in ("max_pos_err_m", "max_rot_err_rad", "n_configs", "self_collision_agreement", "disagreements"):
        assert key in data
    assert data["max_pos_err_m"] <= 1e-5 and data["max_rot_err_rad"] <= 1e-5 and data["n_configs"] >= 1000


def test_cli_failure_prints_a_readable_diff(model_copy):
    urdf = _perturb(model_copy, "wrist_flex_joint", "origin", "0.1255 0 0")
    out = subprocess.run(
        [*MPAHRL, "check-kinematics", "--n", "5", "--no-self-collision", "--drake-urdf", str(urdf)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 1
    assert "fk_position" in out.stdout and "FAIL" in out.stdout


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--n", "0"], "expected a positive integer"),
        (["--drake-urdf", "/nonexistent/fetch.urdf"], "Drake Fetch URDF not found"),
    ],
)
def test_cli_bad_input_is_a_message_not_a_traceback(args, needle):
    out = subprocess.run([*MPAHRL, "check-kinematics", *args], capture_output=True, text=True, timeout=300)
    assert out.returncode == 2
    assert needle in out.stderr
    assert "Traceback" not in out.stderr
