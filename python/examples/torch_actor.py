"""A trained MACA actor in PyTorch.

    maca export --checkpoint runs/first/best --out actor.safetensors
    python torch_actor.py actor.safetensors        # flies one episode with it

``MacaActor.load(path)(obs)`` gives the actions ``maca eval`` flies (without EAS): each UAV
acts on its own observation, ``obs [..., obs_dim] -> actions [...]`` in [-1, 1].
"""

import json

import torch
from safetensors import safe_open
from safetensors.torch import load_file
from torch import nn


class MacaActor(nn.Module):
    def __init__(self, obs_dim: int, hidden: int):
        super().__init__()
        self.l1, self.l2 = nn.Linear(obs_dim, hidden), nn.Linear(hidden, hidden)
        self.out = nn.Linear(hidden, 1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = torch.relu(self.l2(torch.relu(self.l1(obs))))
        return torch.tanh(self.out(h)).squeeze(-1)

    @classmethod
    def load(cls, path: str) -> "MacaActor":
        with safe_open(path, "pt") as f:
            meta = f.metadata()
        actor = cls(int(meta["obs_dim"]), int(meta["hidden"]))
        actor.load_state_dict(load_file(path))
        actor.scenario = json.loads(meta["scenario"])  # what it was trained on
        return actor.eval()


if __name__ == "__main__":
    import sys

    import maca
    import numpy as np

    actor = MacaActor.load(sys.argv[1])
    env = maca.parallel_env(actor.scenario)
    obs, _ = env.reset(seed=0)
    while env.agents:
        with torch.no_grad():
            act = actor(torch.from_numpy(np.stack([obs[a] for a in env.agents]))).numpy()
        obs, _, _, _, _ = env.step({a: act[i : i + 1] for i, a in enumerate(env.agents)})
    print(env.episode_metrics())
