"""A trained MACA actor in numpy only (the same maths as torch_actor.py, no torch needed).

    maca export --checkpoint runs/first/best --out actor.safetensors
    python numpy_actor.py actor.safetensors
"""

import json

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file


class NumpyActor:
    def __init__(self, path: str):
        with safe_open(path, "np") as f:
            meta = f.metadata()
        self.scenario = json.loads(meta["scenario"])
        self.w = load_file(path)  # l1/l2/out .weight [out, in] and .bias, float32

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """obs [..., obs_dim] -> actions [...] in [-1, 1]."""
        w = self.w
        h = np.maximum(obs @ w["l1.weight"].T + w["l1.bias"], 0.0)
        h = np.maximum(h @ w["l2.weight"].T + w["l2.bias"], 0.0)
        return np.tanh(h @ w["out.weight"].T + w["out.bias"])[..., 0]


if __name__ == "__main__":
    import sys

    import maca

    actor = NumpyActor(sys.argv[1])
    env = maca.parallel_env(actor.scenario)
    obs, _ = env.reset(seed=0)
    while env.agents:
        act = actor(np.stack([obs[a] for a in env.agents]))
        obs, _, _, _, _ = env.step({a: act[i : i + 1] for i, a in enumerate(env.agents)})
    print(env.episode_metrics())
