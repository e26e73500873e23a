"""``mpahrl check-scene`` and ``mpahrl show-scene`` end to end."""

from __future__ import annotations

import json
import subprocess
import sys

MPAHRL = [sys.executable, "-m", "mpahrl.cli"]


def test_check_scene_json():
    out = subprocess.run(
        [*MPAHRL, "check-scene", "--layout", "1", "--n", "100", "--json"], capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr[-2000:]
    data = json.loads(out.stdout.strip().splitlines()[-1])
    for key in ("layouts", "n_configs", "agreement", "disagreements"):
        assert key in data
    assert data["layouts"] == ["layout01"] and data["n_configs"] == 100 and data["agreement"] >= 0.99


def test_show_scene_writes_map_and_camera(tmp_path):
    out = subprocess.run(
        [*MPAHRL, "show-scene", "--layout", "5", "--out", str(tmp_path / "m.png"), "--camera"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    for name in ("m.png", "m_camera.png"):
        assert (tmp_path / name).stat().st_size > 20_000


def test_bad_layout_is_a_message():
    out = subprocess.run([*MPAHRL, "check-scene", "--layout", "77"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 2 and "unknown layout 77" in out.stderr and "Traceback" not in out.stderr
