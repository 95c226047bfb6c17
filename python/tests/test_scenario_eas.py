"""Scenarios from names, TOML files, dicts and overrides; EAS from Python."""

import math
from pathlib import Path

import numpy as np
import pytest

import maca

REPO = Path(__file__).resolve().parents[2]


def test_named_and_overridden():
    s = maca.scenario("4u2o")
    assert (s["n_uavs"], s["n_obstacles"], s["name"]) == (4, 2, "4u2o")
    o = maca.scenario("3u1o", uav_speed=7, safety={"d_obs": 25.0})
    assert o["uav_speed"] == 7 and o["safety"]["d_obs"] == 25 and o["safety"]["d_v2v"] == 5
    assert o["name"] == "3u1o+overrides"
    env = maca.parallel_env("3u1o", obstacles={"speed": 7.0})
    assert env.scenario["obstacles"]["speed"] == 7.0


def test_toml_path_and_dict():
    path = REPO / "examples" / "scenarios" / "3u1o-any-side.toml"
    if not path.is_file():
        pytest.skip(f"{path} missing")
    from_file = maca.scenario(path)
    assert from_file == maca.scenario(str(path))
    table = maca.scenario({"n_uavs": 2, "obstacles": {"sides": "any"}})
    assert table["name"] == "2u1o" and table["obstacles"]["sides"] == "any"
    assert table["uav_speed"] == maca.scenario("3u1o")["uav_speed"], "missing fields: the preset"


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"uav_sped": 5.0}, r"unknown field `scenario.uav_sped`.*uav_speed"),
        ({"safety": {"d_ob": 3}}, r"unknown field `scenario.safety.d_ob`.*d_obs"),
        ({"uav_speed": -1.0}, r"scenario.uav_speed: must be a finite number > 0"),
        ({"uav_speed": "fast"}, r"scenario.uav_speed must be a number"),
        ({"n_uavs": 2.5}, r"scenario.n_uavs must be a non-negative integer"),
        ({"spawn_center": [1.0]}, r"scenario.spawn_center must be a list"),
        ({"obstacles": {"sides": "north"}}, r"invalid scenario value"),
        ({"safety": 3}, r"scenario.safety must be a table"),
        ({"spawn_radius": 1.0}, r"scenario.spawn_radius: .*spawns in collision"),
    ],
)
def test_bad_scenarios_name_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        maca.scenario("3u1o", **kwargs)
    with pytest.raises(ValueError, match=match):
        maca.parallel_env("3u1o", **kwargs)


def test_bad_scenario_specs():
    with pytest.raises(ValueError, match="unknown scenario '3uxo'"):
        maca.scenario("3uxo")
    with pytest.raises(ValueError, match="cannot read scenario file"):
        maca.scenario("missing/file.toml")
    with pytest.raises(TypeError, match="scenario must be"):
        maca.scenario(42)


def test_eas_keeps_safe_actions_and_replaces_unsafe_ones():
    clear = {"heading": 0.0, "speed": 5.0, "neighbors": [], "obstacles": []}
    assert maca.eas(clear, 0.4, seed=1) == {"action": pytest.approx(0.4), "changed": False, "feasible": True}
    # An obstacle 22 m ahead closing at 5 m/s: flying on ends within d_obs = 20 m.
    head_on = {"heading": 0.0, "speed": 5.0, "neighbors": [], "obstacles": [[22.0, 0.0, -5.0, 0.0]]}
    d = maca.eas(head_on, 0.0, seed=1)
    assert d["changed"] and d["action"] != 0.0
    assert d == maca.eas(head_on, 0.0, seed=1), "seeded: the same decision"
    # Check the decision against the prediction EAS makes (constant velocities, one step).
    yaw = math.radians(maca.scenario()["yaw_max_deg"]) * d["action"]
    ego = np.array([math.cos(yaw), math.sin(yaw)]) * 5.0
    obstacle = np.array([22.0 - 5.0, 0.0])
    assert (np.linalg.norm(obstacle - ego) > 20.0) == d["feasible"]


def test_eas_on_an_environment_view():
    env = maca.parallel_env("3u1o")
    env.reset(seed=0)
    view = env.local_view("uav_1")
    assert set(view) == {"heading", "speed", "neighbors", "obstacles"}
    assert view["speed"] == 5.0
    assert all(len(r) == 4 for r in view["neighbors"] + view["obstacles"])
    assert maca.eas(view, 0.0, seed=3)["feasible"] in (True, False)


@pytest.mark.parametrize(
    "view,action,error,match",
    [
        ({"heading": 0.0, "speed": 5.0, "neighbors": []}, 0.0, ValueError, "obstacles"),
        ({"heading": math.nan, "speed": 5.0, "neighbors": [], "obstacles": []}, 0.0, ValueError, "finite"),
        ({"heading": 0.0, "speed": 5.0, "neighbors": [[1.0, 2.0]], "obstacles": []}, 0.0, ValueError, r"\[dx, dy, vx, vy\]"),
        ({"heading": 0.0, "speed": 5.0, "neighbors": "x", "obstacles": []}, 0.0, TypeError, "list"),
        ({"heading": 0.0, "speed": 5.0, "neighbors": [], "obstacles": []}, 2.0, ValueError, r"not in \[-1, 1\]"),
    ],
)
def test_eas_bad_input(view, action, error, match):
    with pytest.raises(error, match=match):
        maca.eas(view, action, seed=0)
