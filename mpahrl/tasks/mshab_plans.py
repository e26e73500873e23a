"""MS-HAB's ReplicaCAD task plans -> mpahrl task specs.

MS-HAB stores plans as ``PlanData`` JSON (``rearrange/task_plans/<task>/sequential/<split>/
all.json``): ``{"dataset": "ReplicaCADSetTableTrain", "plans": [{"build_config_name": ...,
"init_config_name": ..., "subtasks": [...]}]}``; each subtask has a ``type`` and, depending on
it, ``obj_id``, ``goal_pos``, ``articulation_id``, ``articulation_handle_link_idx`` and
``articulation_handle_active_joint_idx`` (see ../shared/reference/mshab_spec.md, section 5).
:func:`from_mshab_plan` maps one plan onto the mpahrl format, inserting the Navigate subtasks
that MS-HAB inserts, so ReplicaCAD episodes run through the same code as the embedded tasks.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mpahrl.tasks.schema import DEFAULT_OPEN_FRACTION, OPEN_FRACTION, TaskFileError, TaskSpec, parse_task

_DATASET_TASK = {"TidyHouse": "tidy_house", "PrepareGroceries": "prepare_groceries", "SetTable": "set_table"}


def _task_of(dataset: str) -> str:
    for key, task in _DATASET_TASK.items():
        if key in dataset:
            return task
    raise TaskFileError(f"MS-HAB dataset {dataset!r} names no known task ({', '.join(_DATASET_TASK)})")


def from_mshab_plan(plan: dict[str, Any], dataset: str, index: int = 0) -> TaskSpec:
    """One MS-HAB sequential plan as an mpahrl :class:`TaskSpec` (validated)."""
    where = f"MS-HAB plan {index} of {dataset}"
    try:
        raw = [s for s in plan["subtasks"] if s["type"] != "navigate"]
        build_config = plan["build_config_name"]
    except (KeyError, TypeError) as e:
        raise TaskFileError(f"{where}: missing field {e}") from None
    objects: dict[str, dict] = {}
    arts: dict[str, dict] = {}
    subtasks: list[dict] = []
    for k, s in enumerate(raw):
        t = s.get("type")
        if t in ("pick", "place"):
            obj = s.get("obj_id")
            if not obj:
                raise TaskFileError(f"{where}: subtasks[{k}] ({t}) has no obj_id")
            entry = objects.setdefault(obj, {"name": obj, "goal": {"position": None}})
            if t == "place":
                if "goal_pos" not in s:
                    raise TaskFileError(f"{where}: subtasks[{k}] (place {obj}) has no goal_pos")
                entry["goal"]["position"] = [float(v) for v in s["goal_pos"]]
            target = {"object": obj} if t == "pick" else {"goal_of": obj}
            subtasks += [{"type": "navigate", "target": target}, {"type": t, "object": obj}]
        elif t in ("open", "close"):
            art = s.get("articulation_id")
            if not art:
                raise TaskFileError(f"{where}: subtasks[{k}] ({t}) has no articulation_id")
            kind = s.get("articulation_type", art.split("-")[0])
            arts.setdefault(
                art,
                {
                    "name": art,
                    "joint": int(s.get("articulation_handle_active_joint_idx", 0)),
                    "handle_link": int(s.get("articulation_handle_link_idx", 0)),
                    "open_fraction": OPEN_FRACTION.get(kind, DEFAULT_OPEN_FRACTION),
                },
            )
            subtasks += [{"type": "navigate", "target": {"articulation": art}}, {"type": t, "articulation": art}]
        else:
            raise TaskFileError(f"{where}: subtasks[{k}] has unknown type {t!r}")
    for name, o in objects.items():
        if o["goal"]["position"] is None:  # picked but never placed (e.g. a trailing pick)
            raise TaskFileError(f"{where}: object {name} is picked but has no place subtask with a goal_pos")
    data = {
        "format": "mpahrl-task/1",
        "name": f"{_task_of(dataset)}-{Path(build_config).stem}-{index}",
        "task": _task_of(dataset),
        "scene": {"source": "replicacad", "build_config": build_config},
        "objects": list(objects.values()),
        "articulations": list(arts.values()),
        "subtasks": subtasks,
    }
    return parse_task(data, where)


def load_mshab_plans(path: Path | str) -> list[TaskSpec]:
    """Every plan of an MS-HAB ``PlanData`` JSON file."""
    path = Path(path)
    if not path.is_file():
        raise TaskFileError(f"MS-HAB task plan file not found: {path} (download ReplicaCADRearrange first)")
    try:
        data = json.loads(path.read_text())
        dataset, plans = data["dataset"], data["plans"]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise TaskFileError(f"{path}: not an MS-HAB PlanData file ({e})") from None
    return [from_mshab_plan(p, dataset, i) for i, p in enumerate(plans)]
