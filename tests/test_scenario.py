"""Scenario files: built-ins, the schema's errors (each names its key), overrides, topologies."""

import numpy as np
import pytest

import auv_env
from auv_env.metrics import pair_slots_inverse
from auv_env.world.formation import Formation, adjacency_matrix, normalised_adjacency
from auv_env.world.scenario import ScenarioError, apply_overrides, load_scenario_file, scenario_from_dict

BASE = {
    "name": "t",
    "formation": {
        "slots": [{"position": [0, 0, 0]}, {"position": [-10, -10, 0]}, {"position": [-10, 10, 0]}]
    },
    "auv": [
        {"position": [1, 1, -5], "twist": [0, 0, 0, 2, 0, 0]},
        {"position": [-1, -1, -5]},
        {"position": [0, 0, -5]},
    ],
    "obstacle": [{"center": [5, 10, -3.8], "radius": 2.0}],
}


def with_(**changes):
    raw = apply_overrides(BASE, [])
    raw.update(changes)
    return raw


def test_builtins_load_with_the_papers_set_up():
    assert set(auv_env.builtin_scenarios()) >= {"formation", "multi_obstacle", "moving_obstacle"}
    scn = load_scenario_file("multi_obstacle")
    assert scn.n_auvs == 3 and len(scn.obstacles) == 3 and scn.duration == 50.0
    assert np.allclose(scn.initial_pose[:, :3, 3], [[1, 1, -5], [-1, -1, -5], [0, 0, -5]])
    assert np.allclose(scn.initial_twist[0], [0, 0, 0, 2, 0, 0])
    assert np.allclose(scn.formation.weights, (np.ones((3, 3)) - np.eye(3)) / 2)
    moving = load_scenario_file("moving_obstacle")
    assert np.allclose(moving.obstacles.velocities, [[0, 0.65, 0]])
    assert np.allclose(scn.vehicle.mass, np.diag([5454.5324, 5454.485, 5454.3]))


def test_a_toml_file_loads_like_a_builtin(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(
        'name = "mine"\nduration = 5.0\n[controller]\nk1 = 0.5\n[formation]\ntopology = "line"\n'
        "slots = [{ position = [0, 0, 0] }, { position = [-3, 0, 0] }]\n"
        "[[auv]]\nposition = [0, 0, 0]\n[[auv]]\nposition = [-2, 0, 0]\n"
    )
    scn = load_scenario_file(path)
    assert scn.name == "mine" and scn.controller.k1 == 0.5 and scn.formation.topology == "line"
    assert len(scn.obstacles) == 0


@pytest.mark.parametrize(
    "raw, key",
    [
        (with_(speed=3), "speed"),
        (with_(controller={"k3": 1.0}), r"controller\.k3"),
        (with_(auv=[{"position": [1, 1], "twist": [0] * 6}] * 3), r"auv\[0\]\.position"),
        (
            with_(
                auv=[
                    {"position": [0, 0, 0], "twist": [0] * 5},
                    {"position": [5, 0, 0]},
                    {"position": [9, 0, 0]},
                ]
            ),
            r"auv\[0\]\.twist",
        ),
        (with_(duration=float("nan")), "duration"),
        (with_(obstacle=[{"center": [5, 10, float("inf")], "radius": 2.0}]), r"obstacle\[0\]\.center"),
        (with_(obstacle=[{"center": [5, 10, 0], "radius": -2.0}]), r"obstacle\[0\]\.radius"),
        (with_(obstacle=[{"center": [5, 10, 0], "radius": 2.0, "colour": "red"}]), r"obstacle\[0\]\.colour"),
        (with_(formation={"slots": [{"position": [0, 0, 0]}, {"position": [1, 0, 0]}]}), "formation.slots"),
        (
            with_(
                formation={
                    "adjacency": [[0, 1, 0], [1, 0, 0], [0, 0, 0]],
                    "slots": BASE["formation"]["slots"],
                }
            ),
            "no neighbour",
        ),
        (
            with_(
                formation={
                    "adjacency": [[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]],
                    "slots": BASE["formation"]["slots"] + [{"position": [5, 5, 0]}],
                },
                auv=BASE["auv"] + [{"position": [9, 9, -5]}],
            ),
            "disconnected",
        ),
        (with_(formation={"topology": "tree", "slots": BASE["formation"]["slots"]}), "formation.topology"),
        (with_(obstacle=[{"center": [0, 0, -5], "radius": 1.0}]), r"auv\[2\]\.position.*obstacle\[0\]"),
        (with_(obstacle=[{"center": [0, 0, -5.0], "radius": 0.8}]), r"safety radius"),
        (
            with_(auv=[{"position": [0, 0, 0]}, {"position": [0.1, 0, 0]}, {"position": [9, 0, 0]}]),
            r"auv\[1\]",
        ),
        (with_(controller={"avoidance_plane": "diagonal"}), "controller.avoidance_plane"),
        (with_(controller={"virtual_twin": "yes"}), "controller.virtual_twin"),
        (with_(controller={"k1": -1.0}), "controller.k1"),
        (with_(control_dt=0.1, physics_dt=0.03), "physics_dt"),
        (with_(vehicle={"mass": [1, -1, 1]}), "vehicle.mass"),
        (with_(vehicle={"max_force": [1, 2]}), "vehicle.max_force"),
        (with_(title=3), "title: expected a string"),
        (with_(description=["a"]), "description: expected a string"),
    ],
)
def test_invalid_scenarios_name_the_key(raw, key):
    with pytest.raises(ScenarioError, match=key):
        scenario_from_dict(raw)


def test_missing_auvs_and_unknown_names_and_files():
    with pytest.raises(ScenarioError, match="auv"):
        scenario_from_dict({"name": "x"})
    with pytest.raises(ScenarioError, match="built-ins are"):
        load_scenario_file("multi_obstacles")
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario_file("nowhere/at_all.toml")


def test_overrides_set_nested_keys_and_reject_bad_ones():
    scn = load_scenario_file(
        "multi_obstacle",
        [
            "controller.k1=0.5",
            "duration=20",
            "obstacle.1.radius=1.5",
            "controller.avoidance_plane=vertical",
            "auv.0.twist=[0,0,0,1,0,0]",
        ],
    )
    assert scn.controller.k1 == 0.5 and scn.duration == 20.0 and scn.obstacles.radii[1] == 1.5
    assert scn.controller.avoidance_plane == "vertical" and scn.initial_twist[0, 3] == 1.0
    for bad in (["controller.k1"], ["obstacle.7.radius=1"], ["controller.k1=fast"]):
        with pytest.raises(ScenarioError):
            load_scenario_file("multi_obstacle", bad)
    # the scenario the overrides were applied to is unchanged
    assert load_scenario_file("multi_obstacle").controller.k1 == 1.5


def test_named_topologies():
    assert np.array_equal(
        adjacency_matrix("ring", 4), [[0, 1, 0, 1], [1, 0, 1, 0], [0, 1, 0, 1], [1, 0, 1, 0]]
    )
    assert np.array_equal(adjacency_matrix("line", 3), [[0, 1, 0], [1, 0, 1], [0, 1, 0]])
    assert np.array_equal(adjacency_matrix("star", 3), [[0, 1, 1], [1, 0, 0], [1, 0, 0]])
    assert np.allclose(normalised_adjacency(adjacency_matrix("star", 4)).sum(1), 1)
    f = Formation.from_positions(np.eye(3) * 5, topology="ring")
    # the consensus law's pair slots gbar_01^-1 = gbar_1^-1 gbar_0 (auv_env.metrics, the one definition)
    assert np.allclose(pair_slots_inverse(f.slots)[0][:3, 3], [5, -5, 0])
