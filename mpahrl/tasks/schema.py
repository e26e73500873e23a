"""Long-horizon task definitions as data: a versioned YAML/JSON format and its schema check.

A task file names its scene (an embedded layout, or a ReplicaCAD build config), the objects it
moves (start receptacle, goal receptacle and goal position), the articulations it opens, and
its subtask chain. As in MS-HAB's plans, every manipulation subtask is preceded by a
Navigate subtask whose target is the next manipulation's object, goal or articulation.

Example (abridged)::

    format: mpahrl-task/1
    name: set_table-layout03
    task: set_table
    scene: {source: embedded, layout: 3}
    objects:
      - {name: bowl, start_receptacle: drawer, goal: {receptacle: dining_table, position: [6.9, 2.8, 0.78]}}
    articulations:
      - {name: kitchen_counter, joint: drawer_joint, handle_link: drawer, open_fraction: 0.9}
    subtasks:
      - {type: navigate, target: {articulation: kitchen_counter}}
      - {type: open, articulation: kitchen_counter}
      - {type: navigate, target: {object: bowl}}
      - {type: pick, object: bowl}
      ...

Errors name the file and the field (``subtasks[3].object: unknown object 'bowll'``).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterable

from mpahrl.errors import MpahrlError

FORMAT = "mpahrl-task/1"
TASK_TYPES = ("tidy_house", "set_table", "prepare_groceries")
SUBTASK_TYPES = ("navigate", "pick", "place", "open", "close")
MANIPULATION = ("pick", "place", "open", "close")


class TaskFileError(MpahrlError):
    """A task file is malformed or refers to something its scene does not have."""


@dataclass(frozen=True)
class SceneRef:
    source: str  # "embedded" | "replicacad"
    layout: int | None = None
    build_config: str | None = None


@dataclass(frozen=True)
class ObjectGoal:
    name: str
    start_receptacle: str | None
    goal_receptacle: str | None
    goal_position: tuple[float, float, float]
    """Receptacles may be ``None`` for ReplicaCAD plans, which only give the goal position."""


OPEN_FRACTION: dict[str, float] = {"fridge": 0.75, "kitchen_counter": 0.9}
"""MS-HAB's Open success fraction of the joint range, per articulation kind (others: DEFAULT_OPEN_FRACTION)."""
DEFAULT_OPEN_FRACTION = 0.9
CLOSE_FRACTION = 0.01
"""MS-HAB's Close success: the joint below lower + CLOSE_FRACTION * range."""


@dataclass(frozen=True)
class ArticulationRef:
    """An articulation a task opens/closes. Its handle link and joint are named, or (as in
    MS-HAB's ReplicaCAD plans) given by index in the articulation's link / active-joint list."""

    name: str
    joint: str | int
    handle_link: str | int
    open_fraction: float = DEFAULT_OPEN_FRACTION


@dataclass(frozen=True)
class Subtask:
    type: str
    object: str | None = None
    articulation: str | None = None
    target: dict[str, str] | None = None  # navigate: {object|goal_of|articulation: name}


@dataclass(frozen=True)
class TaskSpec:
    name: str
    task: str
    scene: SceneRef
    objects: tuple[ObjectGoal, ...]
    articulations: tuple[ArticulationRef, ...]
    subtasks: tuple[Subtask, ...]
    format: str = FORMAT

    def object(self, name: str) -> ObjectGoal:
        return next(o for o in self.objects if o.name == name)

    def articulation(self, name: str) -> ArticulationRef:
        return next(a for a in self.articulations if a.name == name)

    def object_progress(self, index: int) -> tuple[frozenset[str], frozenset[str]]:
        """Where the subtasks before ``index`` leave the objects: (picked and not yet placed,
        i.e. carried; placed at their goals). The others stand where the layout put them."""
        picked = {s.object for s in self.subtasks[:index] if s.type == "pick"}
        placed = frozenset(s.object for s in self.subtasks[:index] if s.type == "place")
        return frozenset(picked - placed), placed

    def to_dict(self) -> dict[str, Any]:
        scene = {k: v for k, v in asdict(self.scene).items() if v is not None}
        return {
            "format": self.format,
            "name": self.name,
            "task": self.task,
            "scene": scene,
            "objects": [
                {
                    "name": o.name,
                    "start_receptacle": o.start_receptacle,
                    "goal": {"receptacle": o.goal_receptacle, "position": [round(v, 4) for v in o.goal_position]},
                }
                if o.start_receptacle is not None
                else {"name": o.name, "goal": {"position": [round(v, 4) for v in o.goal_position]}}
                for o in self.objects
            ],
            "articulations": [asdict(a) for a in self.articulations],
            "subtasks": [{k: v for k, v in asdict(s).items() if v is not None} for s in self.subtasks],
        }


class _Ctx:
    """Path of the field being checked, for error messages."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, msg: str) -> TaskFileError:
        return TaskFileError(f"{self.source}: {where}: {msg}")


def _mapping(ctx: _Ctx, value: Any, where: str, required: Iterable[str], optional: Iterable[str] = ()) -> dict:
    if not isinstance(value, dict):
        raise ctx.fail(where, f"expected a mapping, got {type(value).__name__}")
    required, optional = tuple(required), tuple(optional)
    for k in required:
        if k not in value:
            raise ctx.fail(f"{where}.{k}" if where else k, "missing required field")
    unknown = sorted(set(value) - set(required) - set(optional))
    if unknown:
        raise ctx.fail(
            f"{where}.{unknown[0]}" if where else unknown[0],
            f"unknown field (allowed: {', '.join(required + optional)})",
        )
    return value


def _str(ctx: _Ctx, value: Any, where: str) -> str:
    if not isinstance(value, str) or not value:
        raise ctx.fail(where, f"expected a non-empty string, got {value!r}")
    return value


def _vec3(ctx: _Ctx, value: Any, where: str) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ctx.fail(where, f"expected [x, y, z], got {value!r}")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ctx.fail(f"{where}[{i}]", f"expected a finite number, got {v!r}")
        out.append(float(v))
    return tuple(out)  # type: ignore[return-value]


def parse_task(
    data: Any,
    source: str = "<task>",
    known_objects: Iterable[str] | None = None,
    known_articulations: Iterable[str] | None = None,
    known_receptacles: Iterable[str] | None = None,
) -> TaskSpec:
    """Validate ``data`` (a parsed YAML/JSON document) and build a :class:`TaskSpec`.

    ``known_*`` are what the scene has; names outside them are rejected.
    """
    ctx = _Ctx(source)
    top = _mapping(ctx, data, "", ("format", "name", "task", "scene", "objects", "subtasks"), ("articulations",))
    if top["format"] != FORMAT:
        raise ctx.fail("format", f"expected {FORMAT!r}, got {top['format']!r}")
    name = _str(ctx, top["name"], "name")
    task = _str(ctx, top["task"], "task")
    if task not in TASK_TYPES:
        raise ctx.fail("task", f"unknown task {task!r} (one of {', '.join(TASK_TYPES)})")

    sc = _mapping(ctx, top["scene"], "scene", ("source",), ("layout", "build_config"))
    if sc["source"] == "embedded":
        if not isinstance(sc.get("layout"), int) or isinstance(sc.get("layout"), bool):
            raise ctx.fail("scene.layout", f"an embedded scene needs an integer layout, got {sc.get('layout')!r}")
        scene = SceneRef("embedded", layout=sc["layout"])
    elif sc["source"] == "replicacad":
        scene = SceneRef("replicacad", build_config=_str(ctx, sc.get("build_config"), "scene.build_config"))
    else:
        raise ctx.fail("scene.source", f"expected 'embedded' or 'replicacad', got {sc['source']!r}")

    known_o = set(known_objects) if known_objects is not None else None
    known_a = set(known_articulations) if known_articulations is not None else None
    known_r = set(known_receptacles) if known_receptacles is not None else None
    if not isinstance(top["objects"], list):
        raise ctx.fail("objects", "expected a list")
    objects = []
    for i, o in enumerate(top["objects"]):
        w = f"objects[{i}]"
        needs_rec = scene.source == "embedded"
        o = _mapping(
            ctx,
            o,
            w,
            ("name", "goal") + (("start_receptacle",) if needs_rec else ()),
            () if needs_rec else ("start_receptacle",),
        )
        oname = _str(ctx, o["name"], f"{w}.name")
        if known_o is not None and oname not in known_o:
            raise ctx.fail(f"{w}.name", f"unknown object {oname!r} (the scene has: {', '.join(sorted(known_o))})")
        if any(x.name == oname for x in objects):
            raise ctx.fail(f"{w}.name", f"object {oname!r} is listed twice")
        g = _mapping(
            ctx,
            o["goal"],
            f"{w}.goal",
            ("position",) + (("receptacle",) if needs_rec else ()),
            () if needs_rec else ("receptacle",),
        )
        start = _str(ctx, o["start_receptacle"], f"{w}.start_receptacle") if "start_receptacle" in o else None
        goal_r = _str(ctx, g["receptacle"], f"{w}.goal.receptacle") if "receptacle" in g else None
        for fld, rec in ((f"{w}.start_receptacle", start), (f"{w}.goal.receptacle", goal_r)):
            if rec is not None and known_r is not None and rec not in known_r:
                raise ctx.fail(fld, f"unknown receptacle {rec!r} (the scene has: {', '.join(sorted(known_r))})")
        objects.append(ObjectGoal(oname, start, goal_r, _vec3(ctx, g["position"], f"{w}.goal.position")))

    arts = []
    raw_arts = top.get("articulations", [])
    if not isinstance(raw_arts, list):
        raise ctx.fail("articulations", "expected a list")
    for i, a in enumerate(raw_arts):
        w = f"articulations[{i}]"
        a = _mapping(ctx, a, w, ("name", "joint", "handle_link"), ("open_fraction",))
        aname = _str(ctx, a["name"], f"{w}.name")
        if known_a is not None and aname not in known_a:
            raise ctx.fail(f"{w}.name", f"unknown articulation {aname!r} (the scene has: {', '.join(sorted(known_a))})")
        frac = a.get("open_fraction", DEFAULT_OPEN_FRACTION)
        if isinstance(frac, bool) or not isinstance(frac, (int, float)) or not 0.0 < frac <= 1.0:
            raise ctx.fail(f"{w}.open_fraction", f"expected a number in (0, 1], got {frac!r}")
        refs = []
        for fld in ("joint", "handle_link"):
            v = a[fld]
            if isinstance(v, int) and not isinstance(v, bool):
                if v < 0:
                    raise ctx.fail(f"{w}.{fld}", f"an index must be >= 0, got {v}")
                refs.append(v)
            else:
                refs.append(_str(ctx, v, f"{w}.{fld}"))
        arts.append(ArticulationRef(aname, refs[0], refs[1], float(frac)))

    obj_names = {o.name for o in objects}
    art_names = {a.name for a in arts}
    if not isinstance(top["subtasks"], list) or not top["subtasks"]:
        raise ctx.fail("subtasks", "expected a non-empty list")
    subtasks: list[Subtask] = []
    for i, s in enumerate(top["subtasks"]):
        w = f"subtasks[{i}]"
        s = _mapping(ctx, s, w, ("type",), ("object", "articulation", "target"))
        t = s["type"]
        if t not in SUBTASK_TYPES:
            raise ctx.fail(f"{w}.type", f"unknown subtask type {t!r} (one of {', '.join(SUBTASK_TYPES)})")
        if t in ("pick", "place"):
            obj = _str(ctx, s.get("object"), f"{w}.object")
            if obj not in obj_names:
                raise ctx.fail(
                    f"{w}.object", f"unknown object {obj!r} (the task's objects: {', '.join(sorted(obj_names))})"
                )
            subtasks.append(Subtask(t, object=obj))
        elif t in ("open", "close"):
            art = _str(ctx, s.get("articulation"), f"{w}.articulation")
            if art not in art_names:
                raise ctx.fail(
                    f"{w}.articulation",
                    f"unknown articulation {art!r} (the task's articulations: {', '.join(sorted(art_names))})",
                )
            subtasks.append(Subtask(t, articulation=art))
        else:
            tgt = _mapping(ctx, s.get("target"), f"{w}.target", (), ("object", "goal_of", "articulation"))
            if len(tgt) != 1:
                raise ctx.fail(f"{w}.target", "give exactly one of object, goal_of, articulation")
            ((kind, ref),) = tgt.items()
            pool = art_names if kind == "articulation" else obj_names
            if ref not in pool:
                raise ctx.fail(
                    f"{w}.target.{kind}", f"unknown {'articulation' if kind == 'articulation' else 'object'} {ref!r}"
                )
            subtasks.append(Subtask(t, target={kind: ref}))
        if t in MANIPULATION and (i == 0 or subtasks[i - 1].type != "navigate"):
            raise ctx.fail(f"{w}.type", f"a {t} subtask must follow a navigate subtask")
    return TaskSpec(name, task, scene, tuple(objects), tuple(arts), tuple(subtasks), FORMAT)


def load_task_file(path: Path | str, **known) -> TaskSpec:
    """Read and validate a task file (``.yaml``/``.yml`` or ``.json``)."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise TaskFileError(f"task file not found: {path}")
    text = path.read_text()
    try:
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as e:
        raise TaskFileError(
            f"{path}: not valid {'JSON' if path.suffix == '.json' else 'YAML'}: {str(e).splitlines()[0]}"
        ) from None
    return parse_task(data, str(path), **known)


def dump_task(spec: TaskSpec) -> str:
    """The YAML text of ``spec`` (stable key order, so regenerated files diff cleanly)."""
    import yaml

    return yaml.safe_dump(spec.to_dict(), sort_keys=False, default_flow_style=None, width=120)
