"""render_mode="rgb_array": frames as numpy arrays, drawn in Rust (maca-render)."""

import gymnasium
import numpy as np
import pytest
from gymnasium.spaces import Box

import maca


def _zeros(env):
    return {a: np.zeros(1, np.float32) for a in env.agents}


def test_render_returns_uint8_frames_that_follow_the_episode():
    env = maca.parallel_env("3u1o", render_mode="rgb_array")
    assert env.render_mode == "rgb_array"
    assert "rgb_array" in env.metadata["render_modes"]
    assert env.metadata["render_fps"] == 10
    with pytest.raises(RuntimeError, match="reset"):
        env.render()
    env.reset(seed=7)
    first = env.render()
    assert first.shape == (480, 480, 3) and first.dtype == np.uint8
    assert first.min() < 255, "something is drawn on the white background"
    for _ in range(5):
        env.step(_zeros(env))
    later = env.render()
    assert later.shape == first.shape and later.dtype == np.uint8
    assert not np.array_equal(first, later), "two steps, two pictures"
    # The same seed and actions draw the same frames.
    env.reset(seed=7)
    np.testing.assert_array_equal(env.render(), first)
    # The last frame stays after the episode ended, until the next reset.
    while env.agents:
        env.step(_zeros(env))
    end = env.render()
    assert end.shape == (480, 480, 3)
    np.testing.assert_array_equal(env.render(), end)


def test_render_size_mode_none_and_bad_arguments():
    env = maca.parallel_env("4u2o", render_mode="rgb_array", render_size=200, eas=True)
    env.reset(seed=1)
    env.step({a: np.array([0.5], np.float32) for a in env.agents})
    assert env.render().shape == (200, 200, 3)
    plain = maca.parallel_env("3u1o")
    plain.reset(seed=1)
    assert plain.render() is None
    with pytest.raises(ValueError, match="render_mode"):
        maca.parallel_env("3u1o", render_mode="human")
    with pytest.raises(ValueError, match="render_size"):
        maca.parallel_env("3u1o", render_mode="rgb_array", render_size=10)
    with pytest.raises(TypeError, match="render_size"):
        maca.parallel_env("3u1o", render_mode="rgb_array", render_size="big")


class JointEnv(gymnasium.Env):
    """The swarm as one single-agent Gymnasium env (joint action, global state), the shape
    Gymnasium's video wrappers take."""

    metadata = maca.MacaParallelEnv.metadata

    def __init__(self, scenario="3u1o"):
        self.swarm = maca.parallel_env(scenario, render_mode="rgb_array")
        self.render_mode = "rgb_array"
        n = len(self.swarm.possible_agents)
        self.action_space = Box(-1.0, 1.0, shape=(n,), dtype=np.float32)
        self.observation_space = self.swarm.state_space

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.swarm.reset(seed=0 if seed is None else seed)
        return self.swarm.state(), {}

    def step(self, action):
        agents = self.swarm.possible_agents
        _, rew, term, trunc, _ = self.swarm.step(
            {a: action[i : i + 1] for i, a in enumerate(agents)}
        )
        return (
            self.swarm.state(),
            rew[agents[0]],
            any(term.values()),
            any(trunc.values()),
            {},
        )

    def render(self):
        return self.swarm.render()


def test_gymnasium_render_wrappers_take_the_frames():
    # RenderCollection keeps every frame as RecordVideo does before writing them (RecordVideo
    # itself needs moviepy, not installed here).
    env = gymnasium.wrappers.RenderCollection(JointEnv())
    env.reset(seed=7)
    done, steps = False, 0
    while not done and steps < 30:
        _, _, term, trunc, _ = env.step(np.zeros(3, np.float32))
        done, steps = term or trunc, steps + 1
    frames = env.render()
    assert len(frames) == steps + 1
    assert all(f.shape == (480, 480, 3) and f.dtype == np.uint8 for f in frames)
    assert not np.array_equal(frames[0], frames[-1])
