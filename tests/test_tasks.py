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
    assert [s.type for s in st.subtasks] == [
        "navigate",
        "open",
        "navigate",
        "pick",
        "navigate",
        "place",
        "navigate",
        "close",
    ] * 2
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
        (
            lambda d: d["objects"][0]["goal"].update(position=[1.0, "x", 2.0]),
            "objects[0].goal.position[1]",
            "finite number",
        ),
        (
            lambda d: d["objects"][0]["goal"].update(receptacle="bathtub"),
            "objects[0].goal.receptacle",
            "unknown receptacle",
        ),
        (lambda d: d["subtasks"][1].update(object="bowl"), "subtasks[1].object", "unknown object 'bowl'"),
        (lambda d: d["subtasks"][2].update(type="teleport"), "subtasks[2].type", "unknown subtask type"),
        (lambda d: d["subtasks"].pop(0), "subtasks[0].type", "must follow a navigate"),
        (lambda d: d["subtasks"][0].update(colour="red"), "subtasks[0].colour", "unknown field"),
        (lambda d: d["scene"].update(layout="three"), "scene.layout", "integer layout"),
        (
            lambda d: d["subtasks"][0].update(target={"object": "mug", "goal_of": "mug"}),
            "subtasks[0].target",
            "exactly one",
        ),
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
    assert [s.type for s in spec.subtasks] == [
        "navigate",
        "open",
        "navigate",
        "pick",
        "navigate",
        "place",
        "navigate",
        "close",
    ]


def _mshab_set_table_plan() -> dict:
    """A plan in MS-HAB's PlanData structure (mshab_spec.md section 5), written by hand."""
    art = {
        "articulation_type": "kitchen_counter",
        "articulation_id": "kitchen_counter-0",
        "articulation_handle_link_idx": 7,
        "articulation_handle_active_joint_idx": 3,
    }
    return {
        "build_config_name": "v3_sc1_staging_05.scene_instance.json",
        "init_config_name": "train/set_table/episode_12.json",
        "subtasks": [
            {"type": "navigate", "goal_pos": [1.0, 2.0, 0.0]},
            {"type": "open", "obj_id": "024_bowl-0", **art},
            {"type": "pick", "obj_id": "024_bowl-0"},
            {"type": "place", "obj_id": "024_bowl-0", "goal_pos": [-0.9, 1.4, 0.78]},
            {"type": "close", **art},
        ],
    }


def test_mshab_plans_convert_to_the_format(tmp_path):
    import json

    from mpahrl.tasks.mshab_plans import load_mshab_plans

    f = tmp_path / "all.json"
    f.write_text(json.dumps({"dataset": "ReplicaCADSetTableTrain", "plans": [_mshab_set_table_plan()]}))
    (spec,) = load_mshab_plans(f)
    assert spec.task == "set_table" and spec.scene.build_config == "v3_sc1_staging_05.scene_instance.json"
    assert [s.type for s in spec.subtasks] == [
        "navigate",
        "open",
        "navigate",
        "pick",
        "navigate",
        "place",
        "navigate",
        "close",
    ]
    assert spec.object("024_bowl-0").goal_position == (-0.9, 1.4, 0.78)
    (a,) = spec.articulations
    assert (a.handle_link, a.joint, a.open_fraction) == (7, 3, 0.9)
    assert parse_task(yaml.safe_load(dump_task(spec))) == spec  # and it round-trips through a task file


def test_bad_mshab_plans_are_named(tmp_path):
    from mpahrl.tasks.mshab_plans import from_mshab_plan, load_mshab_plans

    plan = _mshab_set_table_plan()
    del plan["subtasks"][3]["goal_pos"]
    with pytest.raises(TaskFileError, match=r"subtasks\[2\] \(place 024_bowl-0\) has no goal_pos"):
        from_mshab_plan(plan, "ReplicaCADSetTableTrain")
    with pytest.raises(TaskFileError, match="names no known task"):
        from_mshab_plan(_mshab_set_table_plan(), "ReplicaCADCookDinner")
    with pytest.raises(TaskFileError, match="not found.*ReplicaCADRearrange"):
        load_mshab_plans(tmp_path / "none.json")


def test_object_progress_says_what_the_chain_carries_and_has_placed():
    """Before each subtask: the objects in the hand (picked, not placed) and those at their goals."""
    t = load_embedded_task(0, "tidy_house")
    types = [s.type for s in t.subtasks]
    first_pick, first_place = types.index("pick"), types.index("place")
    second_pick = types.index("pick", first_place)
    a, b = t.subtasks[first_pick].object, t.subtasks[second_pick].object
    assert t.object_progress(first_pick) == (frozenset(), frozenset())
    assert t.object_progress(first_pick + 1) == (frozenset({a}), frozenset())
    assert t.object_progress(second_pick + 1) == (frozenset({b}), frozenset({a}))
    carried, placed = t.object_progress(len(t.subtasks))
    assert not carried and placed == {o.name for o in t.objects}
