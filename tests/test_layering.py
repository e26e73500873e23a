"""Architecture: data flows one way. The core library never imports sims or the app layer."""

from __future__ import annotations

import ast
from pathlib import Path

from mpahrl.paths import REPO_ROOT

CORE_EXEMPT = {"apps", "cli.py"}


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_core_library_does_not_import_sims_or_apps():
    offenders = []
    for path in (REPO_ROOT / "mpahrl").rglob("*.py"):
        rel = path.relative_to(REPO_ROOT / "mpahrl")
        if rel.parts[0] in CORE_EXEMPT:
            continue
        bad = {m for m in _imports(path) if m == "sims" or m.startswith(("sims.", "mpahrl.apps", "mpahrl.cli"))}
        if bad:
            offenders.append(f"{rel}: {sorted(bad)}")
    assert not offenders, offenders


def test_no_module_outside_the_spec_hard_codes_joint_order():
    """Only fetch_spec.py spells out the joint order."""
    offenders = []
    for path in list((REPO_ROOT / "mpahrl").rglob("*.py")) + list((REPO_ROOT / "sims").rglob("*.py")):
        if path.name == "fetch_spec.py":
            continue
        text = path.read_text()
        if '"root_x_axis_joint",\n' in text and '"root_y_axis_joint",\n' in text and '"torso_lift_joint",\n' in text:
            offenders.append(str(path))
    assert not offenders, offenders


def test_the_scripted_expert_reads_the_env_only_through_its_view():
    """No ``<env>.unwrapped.<x>`` in sims/policies/expert other than ``.unwrapped.view``: the
    expert's inputs are the public SubtaskView, so it runs in the subtask envs and the chain."""
    offenders = []
    for path in (REPO_ROOT / "sims" / "policies" / "expert").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Attribute):
                if node.value.attr == "unwrapped" and node.attr != "view":
                    offenders.append(f"{path.name}:{node.lineno} .unwrapped.{node.attr}")
            if isinstance(node, ast.Attribute) and node.attr in ("agent", "scene", "ctx", "rules"):
                offenders.append(f"{path.name}:{node.lineno} .{node.attr}")
    assert not offenders, offenders
