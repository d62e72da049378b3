"""One validation idiom for every TOML table (auv_env.tables): a typed error naming the key (and the
file) for a wrong type, an unknown key or a value out of range, and nothing changed by a refusal."""

from __future__ import annotations

import copy

import pytest

from auv_env.tables import TableError, check_table, choice, integer, number
from auv_env.world.disturbance import Disturbance
from auv_env.world.scenario import ScenarioError, builtin_toml, load_scenario_file


def test_the_checks_say_what_was_expected():
    checks = {"n": integer(1), "gamma": number(0, 1, low_open=True), "mode": choice("a", "b")}
    table = {"n": 3, "gamma": 1.0, "mode": "b"}
    assert check_table(table, checks, "ppo") is table
    for bad, message in [
        ({"n": 0}, "ppo.n: expected an integer >= 1, got 0"),
        ({"n": True}, "ppo.n: expected an integer >= 1, got True"),
        ({"gamma": 0}, r"ppo.gamma: expected a number in \(0, 1\], got 0"),
        ({"mode": "c"}, "ppo.mode: expected 'a' or 'b', got 'c'"),
        ({"x": 1}, "unknown key\\(s\\) ppo.x; expected one of n, gamma, mode"),
    ]:
        with pytest.raises(TableError, match=message) as err:
            check_table(bad, checks, "ppo")
        assert err.value.key == f"ppo.{next(iter(bad))}" and err.value.source is None


def _train_file(tmp_path, text: str):
    path = tmp_path / "train.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "text, key, message",
    [
        ('[ppo]\nn_steps = "many"\n', "ppo.n_steps", "expected an integer >= 2, got 'many'"),  # type
        ("total_timestep = 10\n", "total_timestep", "unknown training key"),  # unknown key
        ("[ppo]\ngamma = 1.5\n", "ppo.gamma", r"expected a number in \(0, 1\]"),  # range
        ("[[mix]]\nscenario = 'formation'\nn_episodes = 0\n", "mix[0].n_episodes", "an integer >= 1"),
        ("ppo = 3\n", "ppo", "expected a table"),
    ],
)
def test_a_bad_training_file_names_itself_and_the_key_and_changes_nothing(tmp_path, text, key, message):
    from training.train import DEFAULTS, load_config

    before = copy.deepcopy(DEFAULTS)
    overrides = {"ppo": {"n_epochs": 2}}
    path = _train_file(tmp_path, text)
    with pytest.raises(TableError, match=message) as err:
        load_config(path, overrides)
    assert err.value.key == key and err.value.source == str(path)
    assert str(err.value).startswith(f"{path}: ")
    assert DEFAULTS == before and overrides == {"ppo": {"n_epochs": 2}}


def test_a_bad_value_from_an_override_is_not_blamed_on_the_file(tmp_path):
    from training.train import load_config

    path = _train_file(tmp_path, "[ppo]\nn_steps = 64\n")
    with pytest.raises(TableError, match="ppo.n_steps: expected an integer >= 2") as err:
        load_config(path, {"ppo": {"n_steps": 1}})
    assert err.value.source is None and err.value.key == "ppo.n_steps"
    assert load_config(path, {"ppo": {"n_epochs": 1}})["ppo"]["n_steps"] == 64


def test_a_bad_rllib_file_is_the_same_typed_error(tmp_path):
    from training.rllib import load_config

    path = tmp_path / "rllib.toml"
    path.write_text('policies = "each"\n')
    with pytest.raises(TableError, match="policies: expected 'shared' or 'per_agent'") as err:
        load_config(path)
    assert err.value.key == "policies" and err.value.source == str(path)


def test_a_bad_sweep_file_names_itself_and_the_key(tmp_path):
    from training.sweep import load_sweep

    path = tmp_path / "sweep.toml"
    text = 'name = "x"\nseeds = [0]\nout = "{out}"\n[validation]\nscenarios = ["formation"]\nseeds = [5000]\n'
    path.write_text(text.format(out=tmp_path / "out") + "[resources]\nmax_failures = -1\n")
    with pytest.raises(TableError, match="resources.max_failures: expected an integer >= 0") as err:
        load_sweep(path)
    assert err.value.key == "resources.max_failures" and err.value.source == str(path)
    path.write_text(text.format(out=tmp_path / "out") + '[validation2]\nmetric = "x"\n')
    with pytest.raises(TableError, match="unknown key") as err:
        load_sweep(path)
    assert err.value.key == "validation2" and err.value.source == str(path)
    assert not (tmp_path / "out").exists()


def test_a_bad_scenario_file_names_itself_and_the_key(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(builtin_toml("formation") + "\n[disturbance]\nposition_noise = -1.0\n")
    with pytest.raises(
        ScenarioError, match=r"disturbance.position_noise: expected a number in \[0, 1000\]"
    ) as err:
        load_scenario_file(str(path))
    assert isinstance(err.value, TableError) and isinstance(err.value, ValueError)
    assert err.value.key == "disturbance.position_noise" and err.value.source == str(path)
    path.write_text(builtin_toml("formation") + "\n[controller]\nk9 = 1.0\n")
    with pytest.raises(ScenarioError, match="unknown key") as err:
        load_scenario_file(str(path))
    assert err.value.key == "controller.k9" and err.value.source == str(path)


def test_a_disturbance_table_is_checked_and_left_as_it_was():
    table = {"current": [0.1, 0.0, 0.0], "current_tau": 0.0}
    with pytest.raises(TableError, match=r"disturbance.current_tau: expected a number in \(0, 1000\]") as err:
        Disturbance.from_table(table)
    assert err.value.key == "disturbance.current_tau"
    assert table == {"current": [0.1, 0.0, 0.0], "current_tau": 0.0}
    with pytest.raises(TableError, match="unknown key.*disturbance.drift"):
        Disturbance.from_table({"drift": 1.0})
    assert Disturbance.from_table({"current": [0.1, 0, 0], "current_tau": 30}).current_tau == 30.0
