"""The vectorised pool: equal to single environments, auto-reset, bad input."""

import numpy as np
import pytest

import maca


def _singles(name, n, seed, eas=False):
    envs = [maca.parallel_env(name, eas=eas) for _ in range(n)]
    obs = [e.reset(seed=seed + k)[0] for k, e in enumerate(envs)]
    return envs, obs


def _stack(obs, env):
    return np.stack([obs[a] for a in env.possible_agents])


@pytest.mark.parametrize("eas", [False, True])
def test_vecenv_equals_single_envs_with_auto_reset(eas):
    """Every row of the pool is the single environment of its seed; an environment that ends
    restarts with the pool's next seed and reports the observation it ended on."""
    e, seed = 4, 20
    venv = maca.VecEnv("3u1o", num_envs=e, seed=seed, eas=eas)
    obs = venv.reset(seed=seed)
    assert obs.shape == (e, 3, 38) and obs.dtype == np.float32
    envs, single = _singles("3u1o", e, seed, eas)
    for k in range(e):
        np.testing.assert_array_equal(obs[k], _stack(single[k], envs[k]))
    next_seed = seed + e
    rng = np.random.default_rng(0)
    finished = 0
    for t in range(250):
        actions = rng.uniform(-1, 1, size=(e, 3)).astype(np.float32)
        obs, rewards, term, trunc, infos = venv.step(actions)
        assert rewards.dtype == np.float32 and term.dtype == np.bool_
        for k, env in enumerate(envs):
            o, r, te, tr, inf = env.step({a: actions[k, i : i + 1] for i, a in enumerate(env.possible_agents)})
            assert rewards[k] == np.float32(r["uav_0"])
            assert term[k] == te["uav_0"] and trunc[k] == tr["uav_0"]
            if eas:
                assert list(infos["eas"][k]) == [inf[a]["eas"] for a in env.possible_agents]
            if te["uav_0"] or tr["uav_0"]:
                finished += 1
                assert infos["_final_obs"][k]
                np.testing.assert_array_equal(infos["final_obs"][k], _stack(o, env))
                (ep,) = [x for x in infos["episodes"] if x["env"] == k]
                assert ep == {**inf["uav_0"]["episode"], "env": k}
                fresh, _ = env.reset(seed=next_seed)
                next_seed += 1
                np.testing.assert_array_equal(obs[k], _stack(fresh, env))
            else:
                assert "_final_obs" not in infos or not infos["_final_obs"][k]
                np.testing.assert_array_equal(obs[k], _stack(o, env))
    assert finished >= 4, finished
    assert venv.next_seed == next_seed


def test_vecenv_spaces_and_repr():
    venv = maca.VecEnv("4u2o", num_envs=8)
    assert venv.observation_space.shape == (8, 4, 38)
    assert venv.action_space.shape == (8, 4)
    assert venv.single_observation_space.shape == (38,)
    obs = venv.reset()
    assert venv.observation_space.contains(obs)
    assert "4u2o" in repr(venv)


def test_vecenv_accepts_float64_and_lists():
    a = maca.VecEnv("2u1o", num_envs=2, seed=1)
    b = maca.VecEnv("2u1o", num_envs=2, seed=1)
    x = np.array([[0.5, -0.5], [0.1, 0.0]])
    ra = a.step(x)
    rb = b.step(x.tolist())
    np.testing.assert_array_equal(ra[0], rb[0])
    # A strided (non-contiguous) float32 view is read correctly too.
    c = maca.VecEnv("2u1o", num_envs=2, seed=1)
    wide = np.zeros((2, 4), np.float32)
    wide[:, ::2] = x
    np.testing.assert_array_equal(c.step(wide[:, ::2])[0], ra[0])


@pytest.mark.parametrize(
    "bad,error,match",
    [
        (np.zeros((4, 2), np.float32), ValueError, r"shape \[4, 3\]"),
        (np.zeros(12, np.float32), ValueError, r"shape \[4, 3\]"),
        (np.full((4, 3), np.nan, np.float32), ValueError, r"not in \[-1, 1\]"),
        (np.full((4, 3), 1.5, np.float32), ValueError, r"not in \[-1, 1\]"),
        ([["a", "b", "c"]] * 4, TypeError, "numbers"),
    ],
)
@pytest.mark.parametrize("eas", [False, True])
def test_bad_actions_raise_and_change_nothing(bad, error, match, eas):
    venv = maca.VecEnv("3u1o", num_envs=4, seed=2, eas=eas)
    twin = maca.VecEnv("3u1o", num_envs=4, seed=2, eas=eas)
    ok = np.full((4, 3), 0.25, np.float32)
    venv.step(ok)
    twin.step(ok)
    with pytest.raises(error, match=match):
        venv.step(bad)
    for _ in range(30):
        a, b = venv.step(ok), twin.step(ok)
        for x, y in zip(a[:4], b[:4]):
            np.testing.assert_array_equal(x, y)
    assert venv.next_seed == twin.next_seed


def test_bad_construction():
    with pytest.raises(ValueError, match="num_envs"):
        maca.VecEnv("3u1o", num_envs=0)
    with pytest.raises(TypeError, match="num_envs"):
        maca.VecEnv("3u1o", num_envs=2.5)
    with pytest.raises(ValueError, match="seed"):
        maca.VecEnv("3u1o", num_envs=2, seed=-3)
    with pytest.raises(ValueError, match="unknown scenario"):
        maca.VecEnv("3u1x", num_envs=2)
    with pytest.raises(ValueError, match=r"num_envs must be in 1..=65536"):
        maca.VecEnv("3u1o", num_envs=1 << 20)
    # Absurd but finite: 65,536 swarms of 256 UAVs would need hundreds of GiB of observations.
    big = {"n_uavs": 256, "spawn_radius": 400.0, "sensing": {"k_neighbors": 256, "k_obstacles": 4}}
    with pytest.raises(ValueError, match="GiB of observation buffers"):
        maca.VecEnv(big, num_envs=65_536)
