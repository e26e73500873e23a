"""Procedural layouts: deterministic, split, navigable, graspable objects (no simulator)."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict

import numpy as np
import pytest

from mpahrl.errors import ConfigurationError
from sims.scenes.layout import N_LAYOUTS, OBJECTS, SPLITS, TIDY_ITEMS, check_navigable, make_layout

FINGER_OPENING = 0.1  # Fetch gripper, m


def _fingerprint(i: int) -> str:
    return json.dumps(asdict(make_layout(i)), sort_keys=True, default=str)


def test_ten_layouts_with_a_documented_split():
    assert N_LAYOUTS >= 10
    assert sorted(SPLITS["train"] + SPLITS["val"]) == list(range(N_LAYOUTS))
    assert len(SPLITS["train"]) == 8 and len(SPLITS["val"]) == 2
    assert {make_layout(i).split for i in SPLITS["val"]} == {"val"}


def test_layouts_are_deterministic_across_processes():
    code = "import sys; sys.path.insert(0, '.'); from tests.test_layouts import _fingerprint; print(_fingerprint(3))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == _fingerprint(3)


def test_layouts_differ():
    prints = {_fingerprint(i) for i in range(N_LAYOUTS)}
    assert len(prints) == N_LAYOUTS


@pytest.mark.parametrize("i", range(N_LAYOUTS))
def test_every_layout_is_navigable_and_complete(i):
    L = make_layout(i)
    nav = check_navigable(L.walls, L.fixtures)
    assert nav.ok and all(v is not None for v in nav.reachable.values())
    cats = {f.category for f in L.fixtures}
    assert {"kitchen_counter", "fridge", "dining_table", "sofa", "chair"} <= cats
    open_recs = [n for n, (_, r) in L.receptacles().items() if r.kind == "open"]
    assert len(open_recs) >= 4  # counter top + dining table + at least two more
    counter, fridge = L.fixture("kitchen_counter"), L.fixture("fridge")
    assert counter.links[0].joint.type == "prismatic" and counter.handle is not None
    assert fridge.links[0].joint.type == "revolute" and fridge.handle is not None
    assert {p.object for p in L.placements} == {o.name for o in OBJECTS}
    assert L.placement("bowl").receptacle == "drawer" and L.placement("apple").receptacle == "fridge_shelf"


def test_a_blocked_doorway_is_not_navigable():
    from sims.scenes.layout import table

    L = make_layout(0)
    plug = table(4.0, sum(L.doorway) / 2, 0.0, "plug", 0.3, 0.7, 0.8)
    assert not check_navigable(L.walls, L.fixtures + (plug,)).ok


def test_objects_are_graspable_and_plausible():
    assert len(TIDY_ITEMS) >= 5 and {"bowl", "apple"} <= {o.name for o in OBJECTS}
    for o in OBJECTS:
        d = o.dims
        grasp_width = {
            "box": lambda: min(2 * d[0], 2 * d[1]),
            "sphere": lambda: 2 * d[0],
            "cylinder": lambda: 2 * d[0],
            "mug": lambda: 2 * d[0],
            "bottle": lambda: 2 * d[2],
            "bowl": lambda: d[2],
        }[o.shape]()
        assert grasp_width < FINGER_OPENING * 0.95, o.name
        assert 0.05 <= o.mass <= 1.0, o.name
        assert o.category


def test_unknown_layout_is_a_clear_error():
    with pytest.raises(ConfigurationError, match=r"unknown layout 10.*0\.\.9"):
        make_layout(10)


def test_handle_closing_comes_from_the_bars_shape():
    """The fingers close across the bar, read from its geometry (no table of fixture names), so
    a ReplicaCAD articulation gets the same rule: the drawer's horizontal bar is closed on
    vertically, the fridge's vertical bar horizontally."""
    from sims.scenes.subtask_targets import handle_closing

    L = make_layout(0)
    assert handle_closing(L.fixture("kitchen_counter").handle.half_size) == "vertical"
    assert handle_closing(L.fixture("fridge").handle.half_size) == "horizontal"
    assert handle_closing((0.01, 0.01, 0.2)) == "horizontal"
    assert handle_closing((0.2, 0.01, 0.01)) == "vertical"


def _moved_footprint_points(f, link, q: float):
    """World xy of points covering ``link``'s parts (2 cm grid) at joint position ``q``."""
    j = link.joint
    pts = []
    for p in link.parts:
        (cx, cy, _), (hx, hy, _) = p.center, p.half_size
        gx, gy = np.meshgrid(
            np.linspace(cx - hx, cx + hx, max(2, int(2 * hx / 0.02) + 1)),
            np.linspace(cy - hy, cy + hy, max(2, int(2 * hy / 0.02) + 1)),
        )
        pts.append(np.stack([gx.ravel(), gy.ravel()], axis=1))
    P = np.concatenate(pts) - np.asarray(j.origin[:2])
    if j.type == "revolute":
        a = q * float(np.sign(j.axis[2]))  # the axis is vertical: +z turns counter-clockwise
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        P = P @ R.T
    else:
        P = P + q * np.asarray(j.axis[:2])
    return f.to_world(P + np.asarray(j.origin[:2]))


@pytest.mark.parametrize("i", range(N_LAYOUTS))
def test_every_door_and_drawer_moves_through_its_whole_range_clear_of_walls_and_furniture(i):
    """A wall or a piece of furniture in a door's swing stops it short of its joint range (and
    of an Open's target): measured on the old layout 9, whose fridge door met the interior wall
    at 1.54 of its 1.9 rad."""
    L = make_layout(i)
    obstacles = [
        (
            w.name,
            w.center[0] - w.half_size[0],
            w.center[1] - w.half_size[1],
            w.center[0] + w.half_size[0],
            w.center[1] + w.half_size[1],
        )
        for w in L.walls
    ]
    obstacles += [(f.name, *f.footprint()) for f in L.fixtures]
    for f in L.fixtures:
        for link in f.links:
            for q in np.linspace(link.joint.lower, link.joint.upper, 40):
                P = _moved_footprint_points(f, link, float(q))
                for name, x0, y0, x1, y1 in obstacles:
                    if name == f.name:
                        continue
                    inside = (P[:, 0] > x0) & (P[:, 0] < x1) & (P[:, 1] > y0) & (P[:, 1] < y1)
                    assert not inside.any(), f"layout {i}: {f.name}/{link.name} at q={q:.2f} enters {name}"
