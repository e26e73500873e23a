"""The ReplicaCAD path: absent assets give a clear error with the download commands."""

from __future__ import annotations

import subprocess
import sys

import pytest

from sims.scenes.replicacad import AssetMissingError, missing_replicacad_assets, require_replicacad


def test_missing_assets_are_named_with_the_download_command(tmp_path):
    assert len(missing_replicacad_assets(tmp_path)) == 3
    with pytest.raises(AssetMissingError) as e:
        require_replicacad(tmp_path)
    msg = str(e.value)
    assert str(tmp_path / "scene_datasets" / "replica_cad_dataset" / "stages") in msg
    assert "python -m mani_skill.utils.download_asset ReplicaCAD" in msg
    assert "python -m mani_skill.utils.download_asset ReplicaCADRearrange" in msg


def test_present_assets_pass_the_check(tmp_path):
    base = tmp_path / "scene_datasets" / "replica_cad_dataset"
    for sub in ("configs/scenes", "stages", "rearrange"):
        (base / sub).mkdir(parents=True)
    require_replicacad(tmp_path)


def test_the_env_fails_cleanly_without_assets(tmp_path):
    code = (
        "import sims.envs\n"
        "from mpahrl.robot.sapien_fetch import make_maniskill_env\n"
        "from sims.scenes.replicacad import AssetMissingError\n"
        "for env_id in ('mpahrl/ApartmentScene-v0', 'mpahrl/PickSubtask-v0', 'mpahrl/TidyHouse-v0', 'mpahrl/SetTable-v0'):\n"
        "    try:\n"
        "        make_maniskill_env(env_id, scene='replicacad', sim_backend='cpu', render_backend='none')\n"
        "    except AssetMissingError as e:\n"
        "        print('OK', env_id, str(e).replace(chr(10), ' '))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=300,
        env={**__import__("os").environ, "MS_ASSET_DIR": str(tmp_path)},
    )
    lines = out.stdout.splitlines()
    assert len(lines) == 4 and all(l.startswith("OK") for l in lines), out.stdout + out.stderr  # the task envs too
    assert all(str(tmp_path) in l and "download_asset ReplicaCAD" in l for l in lines)
