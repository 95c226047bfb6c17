"""The PettingZoo ParallelEnv: API conformance, equality with `maca rollout`, bad input."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import maca
from conftest import load_trace


@pytest.mark.parametrize("name,eas", [("3u1o", False), ("3u1o", True), ("2u1o", False), ("4u2o", True), ("8u4o", False)])
def test_parallel_api(name, eas):
    parallel_api_test(maca.parallel_env(name, eas=eas), num_cycles=300)


def test_spaces_and_state():
    env = maca.parallel_env("4u2o")
    assert env.possible_agents == ["uav_0", "uav_1", "uav_2", "uav_3"]
    obs, infos = env.reset(seed=5)
    space = env.observation_space("uav_0")
    assert space.shape == (38,) and space.dtype == np.float32
    assert env.action_space("uav_3").shape == (1,)
    for a in env.agents:
        assert obs[a].dtype == np.float32 and space.contains(obs[a])
    state = env.state()
    assert state.shape == (4 * 38,) and env.state_space.contains(state)
    np.testing.assert_array_equal(state, np.concatenate([obs[a] for a in env.possible_agents]))


def _positions(env):
    return env.positions()["uavs"].copy()


@pytest.mark.parametrize("name,seed,eas", [("3u1o", 11, True), ("3u1o", 4, False), ("4u2o", 2, True)])
def test_seeded_episode_equals_the_rollout_trace(run_maca, tmp_path, name, seed, eas):
    """The same (scenario, seed) and actions give the same episode as `maca rollout`, step for
    step: positions, headings, rewards, EAS decisions, collisions, outcome."""
    trace_path = tmp_path / "t.json"
    run_maca("rollout", "--scenario", name, "--policy", "random", "--seed", seed,
             "--eas", "on" if eas else "off", "--trace", trace_path)
    trace = load_trace(trace_path)
    env = maca.parallel_env(name, eas=eas)
    env.reset(seed=seed)
    spawn = trace["steps"][0]
    np.testing.assert_array_equal(_positions(env), [[u["x"], u["y"]] for u in spawn["uavs"]])
    for step in trace["steps"][1:]:
        assert env.agents, f"the Python episode ended before step {step['t']}"
        proposed = {f"uav_{i}": np.array([u["policy_action"]], np.float32) for i, u in enumerate(step["uavs"])}
        _, rewards, terms, truncs, infos = env.step(proposed)
        got = env.positions()
        np.testing.assert_array_equal(got["uavs"], [[u["x"], u["y"]] for u in step["uavs"]], err_msg=f"t={step['t']}")
        np.testing.assert_allclose(np.degrees(got["headings"]), [u["heading_deg"] for u in step["uavs"]], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(got["obstacles"], [[o["x"], o["y"]] for o in step["obstacles"]])
        assert rewards["uav_0"] == step["reward"]
        for i, u in enumerate(step["uavs"]):
            assert infos[f"uav_{i}"]["eas"] == u["eas"]
            assert np.float32(infos[f"uav_{i}"]["action"]) == np.float32(u["action"])
        assert any(i["collision"] for i in infos.values()) == step["collision"]
    assert not env.agents, "the trace ended, so must the episode"
    assert infos["uav_0"]["outcome"] == trace["outcome"]
    assert infos["uav_0"]["episode"]["length"] == len(trace["steps"]) - 1


def test_episode_metrics_equal_maca_rollout(run_maca):
    """The Fig. 5 quantities of an episode: the same numbers as `maca rollout --json`."""
    import json

    want = json.loads(run_maca("rollout", "--scenario", "3u1o", "--policy", "straight",
                               "--seed", 9, "--eas", "on", "--json").stdout)
    env = maca.parallel_env("3u1o", eas=True)
    env.reset(seed=9)
    while env.agents:
        _, _, _, _, infos = env.step({a: np.zeros(1, np.float32) for a in env.agents})
    got = infos["uav_0"]["episode"]
    for key in ["seed", "outcome", "length", "episode_return", "min_dist_obstacle",
                "min_dist_uav", "energy_kj", "eas_interventions", "near_obstacle_steps",
                "uavs_collided"]:
        assert got[key] == want[key], key


def test_termination_and_truncation_follow_the_spec():
    # Flying straight into an obstacle aimed at the swarm ends in a collision: terminated.
    env = maca.parallel_env("3u1o")
    outcomes = {}
    for seed in range(40):
        env.reset(seed=seed)
        while env.agents:
            _, _, terms, truncs, infos = env.step({a: np.zeros(1) for a in env.agents})
        out = infos["uav_0"]["outcome"]
        outcomes[out] = outcomes.get(out, 0) + 1
        assert terms["uav_0"] == (out in ("collision", "cleared"))
        assert truncs["uav_0"] == (out == "timeout")
        if out == "collision":
            assert any(i["collision"] for i in infos.values())
    assert outcomes.get("collision", 0) > 0 and outcomes.get("cleared", 0) > 0, outcomes
    # A short max_steps truncates.
    env = maca.parallel_env("3u1o", max_steps=3)
    env.reset(seed=1)
    for _ in range(3):
        _, _, terms, truncs, infos = env.step({a: np.zeros(1) for a in env.agents})
    assert truncs == {a: True for a in env.possible_agents}
    assert terms == {a: False for a in env.possible_agents}
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_reset_without_seed_continues_the_sequence():
    env = maca.parallel_env("3u1o")
    env.reset(seed=7)
    assert env.episode_metrics()["seed"] == 7
    env.reset()
    assert env.episode_metrics()["seed"] == 8


@pytest.mark.parametrize(
    "bad,error,match",
    [
        ({"uav_0": [0.0], "uav_1": [0.0]}, ValueError, "missing"),
        ({"uav_0": [0.0], "uav_1": [0.0], "uav_2": [0.0, 0.0]}, ValueError, r"shape \(1,\)"),
        ({"uav_0": [np.nan], "uav_1": [0.0], "uav_2": [0.0]}, ValueError, "not in \\[-1, 1\\]"),
        ({"uav_0": [0.0], "uav_1": [1.01], "uav_2": [0.0]}, ValueError, "not in \\[-1, 1\\]"),
        ({"uav_0": [0.0], "uav_1": [-np.inf], "uav_2": [0.0]}, ValueError, "not in \\[-1, 1\\]"),
        ({"uav_0": [0.0], "uav_1": [0.0], "uav_2": [0.0], "uav_9": [0.0]}, ValueError, "unknown agents"),
        ({"uav_0": "left", "uav_1": [0.0], "uav_2": [0.0]}, TypeError, "not a number"),
        ([0.0, 0.0, 0.0], TypeError, "dict"),
    ],
)
@pytest.mark.parametrize("eas", [False, True])
def test_bad_actions_raise_and_change_nothing(bad, error, match, eas):
    env = maca.parallel_env("3u1o", eas=eas)
    env.reset(seed=3)
    env.step({a: np.array([0.3], np.float32) for a in env.agents})
    before = (env.positions(), env.episode_metrics(), env.state().copy())
    with pytest.raises(error, match=match):
        env.step(bad)
    after = (env.positions(), env.episode_metrics(), env.state())
    for k in before[0]:
        np.testing.assert_array_equal(before[0][k], after[0][k])
    assert before[1] == after[1]
    np.testing.assert_array_equal(before[2], after[2])
    # The episode goes on as if the bad call had not happened.
    twin = maca.parallel_env("3u1o", eas=eas)
    twin.reset(seed=3)
    twin.step({a: np.array([0.3], np.float32) for a in twin.agents})
    a = env.step({x: np.array([-0.2], np.float32) for x in env.agents})
    b = twin.step({x: np.array([-0.2], np.float32) for x in twin.agents})
    assert a[1] == b[1]
    for k in a[0]:
        np.testing.assert_array_equal(a[0][k], b[0][k])


def test_render_modes_and_bad_seeds():
    with pytest.raises(ValueError, match="render_mode"):
        maca.parallel_env("3u1o", render_mode="human")
    env = maca.parallel_env("3u1o")
    for seed in (-1, 1.5, "3"):
        with pytest.raises(ValueError, match="seed"):
            env.reset(seed=seed)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({a: [0.0] for a in env.possible_agents})
