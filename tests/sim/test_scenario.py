"""SPEC §2 scenario files (round trip, refusals that name the field) and config validation."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from fleetbid.contracts.errors import ConfigError
from fleetbid.sim.generator import (
    generate,
    instance_from_scenario,
    load_scenario,
    scenario_config,
)
from fleetbid.sim.types import EnvConfig

INSTANCE_FIELDS = (
    "width",
    "height",
    "agent_pos",
    "agent_ability",
    "task_id",
    "task_start",
    "task_end",
    "task_create",
    "task_deadline",
    "task_ability",
)

VALID = {
    "grid": [5, 4],
    "agents": [{"pos": [0, 0], "ability": 0}, {"pos": [4, 3], "ability": 1}],
    "tasks": [
        {"id": 7, "start": [1, 1], "end": [2, 3], "create": 2, "deadline": 30, "ability": 1},
        {"id": 3, "start": [4, 0], "end": [0, 0], "create": 0, "deadline": 20, "ability": 0},
        {"id": 1, "start": [0, 3], "end": [4, 3], "create": 2, "deadline": 2, "ability": 0},
    ],
}


def assert_same_instance(a, b):
    for name in INSTANCE_FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def with_change(path, value):
    """A copy of VALID with the item at ``path`` set to ``value`` (or deleted for ``...``)."""
    data = copy.deepcopy(VALID)
    target = data
    for key in path[:-1]:
        target = target[key]
    if value is ...:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return data


# --------------------------------------------------------------------------- valid files


def test_instance_from_scenario__builds_tasks_in_queue_order():
    inst = instance_from_scenario(VALID, name="three.json")
    assert inst.grid == (5, 4)
    assert inst.agent_pos.tolist() == [[0, 0], [4, 3]]
    assert inst.agent_ability.tolist() == [0, 1]
    assert inst.task_id.tolist() == [3, 1, 7]  # creation, then id
    assert inst.task_create.tolist() == [0, 2, 2]
    assert inst.task_start.tolist() == [[4, 0], [0, 3], [1, 1]]
    assert inst.task_end.tolist() == [[0, 0], [4, 3], [2, 3]]
    assert inst.task_deadline.tolist() == [20, 2, 30]
    assert inst.task_ability.tolist() == [0, 0, 1]
    assert inst.name == "three.json"


def test_scenario__generated_instance_round_trips_through_json():
    inst = generate(EnvConfig(num_agents=5, num_tasks=30, abilities="random"), seed=3, episode=2)
    back = instance_from_scenario(json.loads(json.dumps(inst.to_scenario())))
    assert_same_instance(inst, back)


def test_scenario__file_round_trips_through_to_scenario():
    inst = instance_from_scenario(VALID)
    again = instance_from_scenario(inst.to_scenario())
    assert_same_instance(inst, again)


def test_load_scenario__reads_a_file_named_after_it(tmp_path):
    path = tmp_path / "demo.json"
    path.write_text(json.dumps(VALID))
    inst = load_scenario(path)
    assert inst.name == "demo.json"
    assert_same_instance(inst, instance_from_scenario(VALID))


def test_instance_from_scenario__ability_defaults_to_0():
    data = with_change(("tasks", 0, "ability"), ...)
    assert instance_from_scenario(data).task_ability.tolist() == [0, 0, 0]


def test_instance_from_scenario__lower_ability_than_any_agent_is_fine():
    # a_j >= r_i: a task asking 1 is served by an agent of ability 2 although nobody "has" 1.
    data = with_change(("agents", 1, "ability"), 2)
    assert instance_from_scenario(data).task_ability.tolist() == [0, 0, 1]


def test_scenario_config__matches_the_scenario():
    inst = instance_from_scenario(VALID, name="three.json")
    cfg = scenario_config(inst, lookahead=2, queue=1)
    assert (cfg.width, cfg.height, cfg.num_agents, cfg.num_tasks) == (5, 4, 2, 3)
    assert (cfg.lookahead, cfg.queue, cfg.abilities) == (2, 1, (0, 1))
    assert cfg.run_name == "three.json"
    assert scenario_config(inst, 2, 1, max_steps=9).horizon == 9


# --------------------------------------------------------------------------- invalid files


@pytest.mark.parametrize(
    ("path", "value", "field", "reason"),
    [
        # out-of-grid cells
        (("agents", 0, "pos"), [5, 0], "agents[0].pos", "outside the 5 x 4 grid"),
        (("tasks", 0, "start"), [0, 4], "tasks[0].start", "outside"),
        (("tasks", 2, "end"), [-1, 0], "tasks[2].end", "outside"),
        # start = end
        (("tasks", 1, "end"), [4, 0], "tasks[1].end", "equals start"),
        # ability no agent has
        (("tasks", 0, "ability"), 2, "tasks[0].ability", "no agent has ability 2"),
        (("tasks", 0, "ability"), -1, "tasks[0].ability", "no agent has ability -1"),
        (("agents", 1, "ability"), 3, "agents[1].ability", "must be 0, 1 or 2"),
        # duplicate id
        (("tasks", 2, "id"), 7, "tasks[2].id", "duplicate id 7"),
        # negative time, deadline before create
        (("tasks", 1, "create"), -1, "tasks[1].create", "negative time"),
        (("tasks", 1, "deadline"), -5, "tasks[1].deadline", "negative time"),
        (("tasks", 0, "deadline"), 1, "tasks[0].deadline", "before create 2"),
        # missing fields
        (("grid",), ..., "scenario.grid", "missing"),
        (("agents",), ..., "scenario.agents", "missing"),
        (("tasks",), ..., "scenario.tasks", "missing"),
        (("agents", 0, "pos"), ..., "agents[0].pos", "missing"),
        (("agents", 0, "ability"), ..., "agents[0].ability", "missing"),
        (("tasks", 1, "id"), ..., "tasks[1].id", "missing"),
        (("tasks", 1, "start"), ..., "tasks[1].start", "missing"),
        (("tasks", 1, "end"), ..., "tasks[1].end", "missing"),
        (("tasks", 1, "create"), ..., "tasks[1].create", "missing"),
        (("tasks", 1, "deadline"), ..., "tasks[1].deadline", "missing"),
        # wrong types
        (("grid",), "5x4", "grid", "expected [W, H]"),
        (("grid",), [5], "grid", "expected [W, H]"),
        (("grid",), [5.0, 4], "grid[0]", "expected an integer"),
        (("grid",), [0, 4], "grid", "at least 2 cells"),
        (("grid",), [1, 1], "grid", "at least 2 cells"),
        (("agents",), {"pos": [0, 0]}, "agents", "non-empty list"),
        (("agents",), [], "agents", "non-empty list"),
        (("tasks",), [], "tasks", "non-empty list"),
        (("agents", 0), [0, 0], "agents[0]", "expected an object"),
        (("tasks", 0), "task", "tasks[0]", "expected an object"),
        (("agents", 0, "pos"), [1.5, 2], "agents[0].pos[0]", "expected an integer"),
        (("agents", 0, "pos"), [1, 2, 3], "agents[0].pos", "expected a cell"),
        (("agents", 0, "pos"), "0,0", "agents[0].pos", "expected a cell"),
        (("tasks", 1, "create"), "0", "tasks[1].create", "expected an integer"),
        (("tasks", 1, "deadline"), 20.5, "tasks[1].deadline", "expected an integer"),
        (("tasks", 1, "id"), True, "tasks[1].id", "expected an integer"),
        (("tasks", 1, "ability"), None, "tasks[1].ability", "expected an integer"),
    ],
)
def test_instance_from_scenario__refuses_and_names_the_field(path, value, field, reason):
    with pytest.raises(ConfigError) as info:
        instance_from_scenario(with_change(path, value))
    assert info.value.field == field
    assert reason in info.value.reason
    assert str(info.value).startswith(f"{field}: ")


def test_instance_from_scenario__refuses_a_non_object():
    with pytest.raises(ConfigError, match="scenario: expected a JSON object"):
        instance_from_scenario([1, 2, 3])


def test_load_scenario__malformed_json_names_the_file_and_position(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"grid": [5, 4],\n "agents": [}')
    with pytest.raises(ConfigError, match=r"broken\.json: invalid JSON at line 2 column") as info:
        load_scenario(path)
    assert "broken.json" in info.value.field


def test_load_scenario__invalid_content_names_file_and_field(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(with_change(("tasks", 1, "end"), [4, 0])))
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert info.value.field == "bad.json: tasks[1].end"
    assert str(info.value) == "bad.json: tasks[1].end: equals start [4, 0]"


def test_load_scenario__missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_scenario(tmp_path / "nowhere.json")


def test_config_error__is_a_value_error():
    assert issubclass(ConfigError, ValueError)


# --------------------------------------------------------------------------- EnvConfig


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"lookahead": 0}, "lookahead"),
        ({"lookahead": -3}, "lookahead"),
        ({"queue": -1}, "queue"),
        ({"num_agents": 0}, "agents"),
        ({"num_tasks": 0}, "tasks"),
        ({"width": 0}, "grid"),
        ({"width": 1, "height": 1}, "grid"),
        ({"load": 0.0}, "load"),
        ({"load": -0.5}, "load"),
        ({"arrival_rate": 0.0}, "arrival_rate"),
        ({"slack_min": -1}, "slack_min"),
        ({"slack_min": 10, "slack_max": 9}, "slack_max"),
        ({"initial_tasks": 21}, "initial_tasks"),
        ({"initial_tasks": -1}, "initial_tasks"),
        ({"max_steps": 0}, "max_steps"),
        ({"abilities": "fixed"}, "abilities"),
        ({"abilities": (0, 1, 2)}, "abilities"),  # 4 agents, 3 levels
        ({"abilities": (0, 1, 2, 3)}, "abilities"),
    ],
)
def test_env_config__refuses_bad_values_naming_the_field(changes, field):
    with pytest.raises(ConfigError) as info:
        EnvConfig(**changes)
    assert info.value.field == field


def test_env_config__defaults_are_the_reports_4a20t_k5_n0():
    cfg = EnvConfig()
    assert (cfg.width, cfg.height, cfg.num_agents, cfg.num_tasks) == (10, 10, 4, 20)
    assert (cfg.lookahead, cfg.queue, cfg.load, cfg.slack_min, cfg.slack_max) == (5, 0, 0.8, 15, 35)
    assert cfg.grid == (10, 10)
    assert cfg.with_(queue=2).run_name == "4A20T_K5_N2"


def test_env_config__edge_values_are_accepted():
    EnvConfig(lookahead=1, queue=0, num_agents=1, num_tasks=1, width=2, height=1)
    EnvConfig(initial_tasks=0)
    EnvConfig(initial_tasks=20, slack_min=0, slack_max=0)
