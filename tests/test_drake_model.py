"""The generated Drake Fetch: geometry equals SAPIEN's, filters, staleness, bad files."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from mpahrl.errors import RobotModelError
from mpahrl.paths import DRAKE_FETCH_DIR
from mpahrl.robot.drake_export import model_status, sha256_file
from mpahrl.robot.drake_fetch import DrakeFetch, parse_srdf_pairs


def _obj_vertices(path: Path) -> np.ndarray:
    return np.array(
        [[float(x) for x in line.split()[1:4]] for line in path.read_text().splitlines() if line.startswith("v ")]
    )


def test_collision_hulls_are_never_smaller_than_sapiens(sapien_fetch):
    """Every vertex of PhysX's cooked hull lies inside (or on) the Drake hull of that link."""
    hulls = sapien_fetch.collision_hulls()
    assert len(hulls) >= 19
    for link, shapes in hulls.items():
        for i, (verts, _) in enumerate(shapes):
            drake_v = _obj_vertices(DRAKE_FETCH_DIR / "meshes" / "collision" / f"{link}_{i}.obj")
            eq = ConvexHull(drake_v).equations  # a.x + b <= 0 inside
            outside = (verts @ eq[:, :3].T + eq[:, 3]).max()
            assert outside <= 1e-7, f"{link}: SAPIEN vertex {outside:.2e} m outside the Drake hull"
            assert len(drake_v) <= 256, f"{link}: hull has {len(drake_v)} vertices (slow)"


def test_drake_has_the_same_collision_bodies_as_sapien(drake_fetch, sapien_fetch):
    with_geometry = {n for n, b in drake_fetch.bodies.items() if drake_fetch.plant.GetCollisionGeometriesForBody(b)}
    assert with_geometry == set(sapien_fetch.collision_hulls())


def test_srdf_pairs_are_collision_filters(drake_fetch):
    pairs = parse_srdf_pairs(DRAKE_FETCH_DIR / "fetch.srdf")
    assert len(pairs) == 10 == drake_fetch.n_filtered_pairs
    for a, b in pairs:
        assert drake_fetch.collision_filtered(a, b), (a, b)
    assert not drake_fetch.collision_filtered("gripper_link", "base_link")


def test_rest_pose_is_collision_free_in_both_engines(spec, drake_fetch, sapien_fetch):
    drake_fetch.set_q(spec.rest_qpos)
    assert not drake_fetch.has_collisions()
    assert not [c for c in sapien_fetch.self_contacts(spec.rest_qpos) if c.min_separation < 0]


def test_tcp_frames(spec, drake_fetch):
    drake_fetch.set_q(spec.rest_qpos)
    np.testing.assert_allclose(drake_fetch.tcp_transform(), drake_fetch.link_transform("gripper_link"))
    # MS-HAB's ee-rest target is 0.5, 0, 1.25 in base_link; the rest pose sits within 5 cm of it.
    assert np.linalg.norm(drake_fetch.finger_midpoint() - [0.5, 0.0, 1.25]) < 0.05


def test_missing_model_names_the_fix(tmp_path):
    with pytest.raises(RobotModelError, match=r"not found.*Check the path"):
        DrakeFetch(urdf=tmp_path / "absent.urdf")
    assert "no generated Drake Fetch" in model_status(tmp_path)


def test_corrupt_urdf_is_a_clear_error(model_copy):
    urdf = model_copy / "fetch.urdf"
    urdf.write_text(urdf.read_text()[:5000])  # truncated mid-file
    with pytest.raises(RobotModelError, match="Drake could not parse the Fetch URDF"):
        DrakeFetch(urdf=urdf)


def test_stale_model_is_rejected(model_copy, monkeypatch):
    assert model_status(model_copy) is None
    manifest = json.loads((model_copy / "manifest.json").read_text())
    manifest["source"]["urdf_sha256"] = "0" * 64
    (model_copy / "manifest.json").write_text(json.dumps(manifest))
    assert "stale (changed: urdf_sha256)" in model_status(model_copy)
    import mpahrl.robot.drake_export as ex

    monkeypatch.setattr("mpahrl.robot.drake_fetch.DRAKE_FETCH_DIR", model_copy)
    with pytest.raises(RobotModelError, match="stale.*make setup"):
        ex.require_current_model(model_copy)


def test_export_is_deterministic_and_atomic(tmp_path):
    """Two exports give identical files; the generated manifest matches the installed model."""
    from mpahrl.robot.drake_export import export_drake_fetch

    a = export_drake_fetch(tmp_path / "a")
    manifest_a = json.loads((a.out_dir / "manifest.json").read_text())
    installed = json.loads((DRAKE_FETCH_DIR / "manifest.json").read_text())
    assert manifest_a == installed
    assert [p.name for p in tmp_path.iterdir()] == ["a"]  # no temporary folders left
    for rel, digest in manifest_a["files"].items():
        assert sha256_file(a.out_dir / rel) == digest


def test_no_registry_host_is_written_into_the_repo():
    from mpahrl.paths import REPO_ROOT

    pattern = re.compile(r"deb\.debian\.org|debian\.org/debian|pypi\.org|files\.pythonhosted")
    for path in list((REPO_ROOT / "tools").rglob("*")) + [REPO_ROOT / "Makefile", REPO_ROOT / ".ci" / "run"]:
        if path.is_file():
            assert not pattern.search(path.read_text(errors="ignore")), path


def test_visuals_load_in_meshcat():
    """Every visual mesh is accepted by Drake's Meshcat (STL visuals were converted to OBJ)."""
    import logging

    from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role
    from pydrake.planning import RobotDiagramBuilder

    from mpahrl.robot.drake_fetch import add_fetch

    class Collect(logging.Handler):
        def __init__(self):
            super().__init__(level=logging.WARNING)
            self.messages: list[str] = []

        def emit(self, record):
            self.messages.append(record.getMessage())

    log = logging.getLogger("drake")
    handler, old = Collect(), log.level
    log.addHandler(handler)
    log.setLevel(logging.WARNING)
    try:
        b = RobotDiagramBuilder(0.0)
        add_fetch(b.plant(), b.scene_graph())
        b.plant().Finalize()
        meshcat = Meshcat()
        MeshcatVisualizer.AddToBuilder(
            b.builder(), b.scene_graph(), meshcat, MeshcatVisualizerParams(role=Role.kIllustration)
        )
        diagram = b.Build()
        diagram.ForcedPublish(diagram.CreateDefaultContext())
        html = meshcat.StaticHtml()
    finally:
        log.removeHandler(handler)
        log.setLevel(old)
    mesh_warnings = [m for m in handler.messages if "mesh" in m.lower() or "unsupported" in m.lower()]
    assert not mesh_warnings, mesh_warnings[:3]
    for link in ("base_link", "gripper_link", "l_wheel_link", "laser_link", "torso_lift_link"):
        assert meshcat.HasPath(f"/drake/visualizer/fetch/{link}"), link
    assert len(html) > 5_000_000  # the meshes themselves are embedded
