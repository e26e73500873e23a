"""``mpahrl demo``: one task episode, teleport-free, and a report page that loads clean."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest


def test_demo_command_runs_a_task_and_writes_a_checked_report(tmp_path, task_env_kwargs):
    from mpahrl.apps.report import chromium_path

    try:
        chromium_path()
    except Exception as e:  # noqa: BLE001
        pytest.skip(f"no Chromium here: {e}")
    caches = {"MPAHRL_REGION_DIR": str(tmp_path / "regions"), "MPAHRL_SPAWN_DIR": str(tmp_path / "spawns")}
    p = subprocess.run(
        [
            *(sys.executable, "-m", "mpahrl.cli", "demo", "--out", str(tmp_path), "--n-check", "10"),
            *("--max-steps", "80", "--env", json.dumps(task_env_kwargs)),  # the coarse test maps
        ],
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ, **caches},  # the maps it builds go to the test's folder, not the repo's outputs/
    )
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "[demo] PASS" in p.stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["passed"] and summary["page"]["ok"], summary["page"]
    assert summary["page"]["videos"] == 1 and summary["page"]["images"] >= 2 and summary["page"]["frames"] == 1
    ep = summary["episode"]
    assert ep["task"] == "set_table" and ep["steps"] == 80 and ep["end_reason"] == "step_cap"
    page = (tmp_path / "report.html").read_text()
    assert "episode/videos/layout00_seed0.mp4" in page and "zeta" in page


def test_a_broken_image_fails_the_page_check(tmp_path):
    from mpahrl.apps import report as rp

    try:
        rp.chromium_path()
    except Exception as e:  # noqa: BLE001
        pytest.skip(f"no Chromium here: {e}")
    page = rp.write_report(tmp_path, "t", {"a": 1}, [("missing", rp.img("nothing.png", "x"))])
    res = rp.check_page(page, wait_ms=300)
    assert not res["ok"] and res["broken_media"] == ["nothing.png"]
