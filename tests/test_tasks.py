"""Task files: committed, current, valid; malformed ones rejected with the field named."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from mpahrl.tasks.schema import TaskFileError, dump_task, load_task_file, parse_task
from sims.scenes.layout import N_LAYOUTS, make_layout
from sims.scenes.task_gen import TASK_DIR, known_names, load_embedded_task

DATA = Path(__file__).parent / "data"


def test_committed_task_files_are_current():
    from mpahrl.apps.scenes import run_build_tasks

    assert run_build_tasks(check=True) == 0
    assert len(list(TASK_DIR.glob("*.yaml"))) == 2 * N_LAYOUTS


@pytest.mark.parametrize("i", range(N_LAYOUTS))
def test_every_layout_has_tidy_house_and_set_table(i):
    th = load_embedded_task(i, "tidy_house")
    assert len(th.objects) == 5 and len(th.subtasks) == 20
    assert [s.type for s in th.subtasks[:4]] == ["navigate", "pick", "navigate", "place"]
    for o in th.objects:
        assert o.goal_receptacle != o.start_receptacle
    st = load_embedded_task(i, "set_table")
    assert {o.name: o.start_receptacle for o in st.objects} == {"bowl": "drawer", "apple": "fridge_shelf"}
    assert {o.goal_receptacle for o in st.objects} == {"dining_table"}
    assert [s.type for s in st.subtasks] == ["navigate", "open", "navigate", "pick", "navigate", "place", "navigate", "close"] * 2
    L = make_layout(i)
    for o in th.objects + st.objects:  # goal positions lie on their receptacle
        _, (x0, y0, x1, y1) = L.receptacle_world(o.goal_receptacle)
        assert x0 <= o.goal_position[0] <= x1 and y0 <= o.goal_position[1] <= y1


def test_round_trip():
    spec = load_embedded_task(2, "set_table")
    assert parse_task(yaml.safe_load(dump_task(spec)), **known_names(make_layout(2))) == spec


def _raw(i=0, task="tidy_house"):
    return yaml.safe_load((TASK_DIR / f"{task}-layout{i:02d}.yaml").read_text())


def _mutate(fn):
    d = copy.deepcopy(_raw())
    fn(d)
    return d


@pytest.mark.parametrize(
    "mutation, field, message",
    [
        (lambda d: d.pop("subtasks"), "subtasks", "missing required field"),
        (lambda d: d.update(format="mpahrl-task/0"), "format", "expected 'mpahrl-task/1'"),
        (lambda d: d.update(task="cook_dinner"), "task", "unknown task"),
        (lambda d: d["objects"][1].update(name="cann"), "objects[1].name", "unknown object 'cann'"),
        (lambda d: d["objects"][0]["goal"].update(position=[1.0, "x", 2.0]), "objects[0].goal.position[1]", "finite number"),
        (lambda d: d["objects"][0]["goal"].update(receptacle="bathtub"), "objects[0].goal.receptacle", "unknown receptacle"),
        (lambda d: d["subtasks"][1].update(object="bowl"), "subtasks[1].object", "unknown object 'bowl'"),
        (lambda d: d["subtasks"][2].update(type="teleport"), "subtasks[2].type", "unknown subtask type"),
        (lambda d: d["subtasks"].pop(0), "subtasks[0].type", "must follow a navigate"),
        (lambda d: d["subtasks"][0].update(colour="red"), "subtasks[0].colour", "unknown field"),
        (lambda d: d["scene"].update(layout="three"), "scene.layout", "integer layout"),
        (lambda d: d["subtasks"][0].update(target={"object": "mug", "goal_of": "mug"}), "subtasks[0].target", "exactly one"),
    ],
)
def test_malformed_task_files_name_the_field(mutation, field, message):
    with pytest.raises(TaskFileError) as e:
        parse_task(_mutate(mutation), "t.yaml", **known_names(make_layout(0)))
    assert f"t.yaml: {field}: " in str(e.value) and message in str(e.value), str(e.value)


def test_unreadable_files(tmp_path):
    with pytest.raises(TaskFileError, match="not found"):
        load_task_file(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("format: [unclosed\n")
    with pytest.raises(TaskFileError, match="not valid YAML"):
        load_task_file(bad)
    badj = tmp_path / "bad.json"
    badj.write_text("{")
    with pytest.raises(TaskFileError, match="not valid JSON"):
        load_task_file(badj)


def test_the_format_describes_replicacad_task_plans():
    spec = load_task_file(DATA / "replicacad_set_table_example.yaml")
    assert spec.scene.source == "replicacad" and spec.scene.build_config.startswith("v3_sc0_staging")
    assert [s.type for s in spec.subtasks] == ["navigate", "open", "navigate", "pick", "navigate", "place", "navigate", "close"]
