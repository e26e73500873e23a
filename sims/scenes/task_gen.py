"""TidyHouse and SetTable task definitions for every embedded layout (deterministic).

TidyHouse: 5 of the layout's TidyHouse items, each moved from its start receptacle to a free
spot on a different open receptacle. SetTable: the bowl from the kitchen drawer and the apple
from the fridge to the dining table, with the drawer and the fridge opened and closed again.
The chains follow MS-HAB's plans: a Navigate before every manipulation subtask.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mpahrl.tasks.schema import OPEN_FRACTION, ArticulationRef, ObjectGoal, SceneRef, Subtask, TaskSpec, load_task_file
from sims.scenes.layout import N_LAYOUTS, TIDY_ITEMS, Layout, make_layout

TASK_DIR = Path(__file__).resolve().parent / "tasks"


def _free_spot(
    rng, layout: Layout, rec: str, radius: float, taken: list[tuple[float, float, float]]
) -> tuple[float, float, float]:
    f, r = layout.receptacles()[rec]
    hx, hy = r.half_extent[0] - radius * 0.7, r.half_extent[1] - radius * 0.7
    for _ in range(200):
        lx, ly = r.center[0] + rng.uniform(-hx, hx), r.center[1] + rng.uniform(-hy, hy)
        w = f.to_world([lx, ly])
        if all(math.hypot(w[0] - a, w[1] - b) > radius + rad + 0.03 for a, b, rad in taken):
            return float(w[0]), float(w[1]), float(r.center[2])
    raise RuntimeError(f"layout {layout.index}: no free spot on {rec}")  # pragma: no cover


def _taken(layout: Layout) -> list[tuple[float, float, float]]:
    specs = {o.name: o for o in layout.objects}
    return [(p.position[0], p.position[1], specs[p.object].radius_xy) for p in layout.placements]


def _goal(layout: Layout, name: str, xyz) -> tuple[float, float, float]:
    """Goal position of ``name``'s centre when standing at surface point ``xyz``."""
    o = next(o for o in layout.objects if o.name == name)
    return (round(xyz[0], 4), round(xyz[1], 4), round(xyz[2] + o.half_height + 0.002, 4))


def tidy_house(layout: Layout) -> TaskSpec:
    rng = np.random.default_rng([7, layout.index])
    specs = {o.name: o for o in layout.objects}
    items = [str(x) for x in rng.choice(TIDY_ITEMS, size=5, replace=False)]
    open_recs = sorted(n for n, (_, r) in layout.receptacles().items() if r.kind == "open")
    taken = _taken(layout)
    objects, subtasks = [], []
    for name in items:
        start = str(layout.placement(name).receptacle)
        goal_rec = str(rng.choice([r for r in open_recs if r != start]))
        spot = _free_spot(rng, layout, goal_rec, specs[name].radius_xy, taken)
        taken.append((spot[0], spot[1], specs[name].radius_xy))
        objects.append(ObjectGoal(name, start, goal_rec, _goal(layout, name, spot)))
        subtasks += [
            Subtask("navigate", target={"object": name}),
            Subtask("pick", object=name),
            Subtask("navigate", target={"goal_of": name}),
            Subtask("place", object=name),
        ]
    return TaskSpec(
        f"tidy_house-layout{layout.index:02d}",
        "tidy_house",
        SceneRef("embedded", layout=layout.index),
        tuple(objects),
        (),
        tuple(subtasks),
    )


def set_table(layout: Layout) -> TaskSpec:
    rng = np.random.default_rng([11, layout.index])
    specs = {o.name: o for o in layout.objects}
    taken = _taken(layout)
    objects, subtasks = [], []
    arts = (
        ArticulationRef("kitchen_counter", "drawer_joint", "drawer", OPEN_FRACTION["kitchen_counter"]),
        ArticulationRef("fridge", "door_joint", "door", OPEN_FRACTION["fridge"]),
    )
    for name, art in (("bowl", "kitchen_counter"), ("apple", "fridge")):
        spot = _free_spot(rng, layout, "dining_table", specs[name].radius_xy, taken)
        taken.append((spot[0], spot[1], specs[name].radius_xy))
        objects.append(
            ObjectGoal(name, str(layout.placement(name).receptacle), "dining_table", _goal(layout, name, spot))
        )
        subtasks += [
            Subtask("navigate", target={"articulation": art}),
            Subtask("open", articulation=art),
            Subtask("navigate", target={"object": name}),
            Subtask("pick", object=name),
            Subtask("navigate", target={"goal_of": name}),
            Subtask("place", object=name),
            Subtask("navigate", target={"articulation": art}),
            Subtask("close", articulation=art),
        ]
    return TaskSpec(
        f"set_table-layout{layout.index:02d}",
        "set_table",
        SceneRef("embedded", layout=layout.index),
        tuple(objects),
        arts,
        tuple(subtasks),
    )


def task_path(layout_index: int, task: str) -> Path:
    return TASK_DIR / f"{task}-layout{layout_index:02d}.yaml"


def known_names(layout: Layout) -> dict[str, set[str]]:
    """What a task file may refer to in ``layout``."""
    return {
        "known_objects": {o.name for o in layout.objects},
        "known_articulations": {f.name for f in layout.fixtures if f.articulated},
        "known_receptacles": set(layout.receptacles()),
    }


def load_embedded_task(layout_index: int, task: str) -> TaskSpec:
    """The committed task file of ``task`` on embedded layout ``layout_index``, validated."""
    layout = make_layout(layout_index)
    spec = load_task_file(task_path(layout_index, task), **known_names(layout))
    if spec.scene.layout != layout_index:
        from mpahrl.tasks.schema import TaskFileError

        raise TaskFileError(
            f"{task_path(layout_index, task)}: scene.layout is {spec.scene.layout}, expected {layout_index}"
        )
    return spec


def write_task_files(check: bool = False) -> list[str]:
    """Write every layout's task files atomically, or with ``check`` only compare them;
    returns the names of files that were (or would be) out of date."""
    from mpahrl import atomic_io
    from mpahrl.tasks.schema import dump_task

    stale = []
    for path, spec in all_generated().items():
        text = (
            f"# generated by tools/build_tasks.py from embedded layout {spec.scene.layout}; do not edit\n"
            + dump_task(spec)
        )
        if not path.is_file() or path.read_text() != text:
            stale.append(path.name)
            if not check:
                atomic_io.write_text(path, text)
    return stale


def all_generated() -> dict[Path, TaskSpec]:
    return {
        task_path(i, s.task): s
        for i in range(N_LAYOUTS)
        for s in (tidy_house(make_layout(i)), set_table(make_layout(i)))
    }
