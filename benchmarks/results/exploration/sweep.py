"""Exploration: unlearning settings on one agent, via the Python API."""

import itertools
import json
import sys
import time

import torch

torch.set_num_threads(1)
from pathlib import Path

from trl_unlearn.data import region_mask, split_forget_retain, stored_steps
from trl_unlearn.evaluation import evaluate
from trl_unlearn.pipeline import get_agent, get_trajectories
from trl_unlearn.regions import Region
from trl_unlearn.training import PPOConfig
from trl_unlearn.unlearning import UnlearningConfig, unlearn

env_id = sys.argv[1]
base = int(sys.argv[2])
grid = json.loads(sys.argv[3])
frames = 500000 if env_id.startswith("Cart") else 2000000
region = Region("x[0] > 0" if env_id.startswith("Cart") else "|x[4]| > 0.2")
cache = Path("/work/main/cache")
agent, _ = get_agent(env_id, PPOConfig(total_frames=frames), base, cache_dir=cache, progress=False)
buf, _ = get_trajectories(agent, episodes=1000, seed=0, cache_dir=cache, progress=False)
steps = stored_steps(buf)
mask = region_mask(steps, region)
eps = int(sys.argv[4]) if len(sys.argv) > 4 else 50
b = evaluate(agent.policy, env_id, region, episodes=eps, seed=10042)
bd = evaluate(agent.policy, env_id, region, episodes=eps, seed=10042, deterministic=True)
print(
    f"BASE seed {base}: frf {b.frf:.3f} ret {b.return_mean:.1f} | det frf {bd.frf:.3f} ret {bd.return_mean:.1f}",
    flush=True,
)
keys = list(grid)
for values in itertools.product(*grid.values()):
    cfg = dict(zip(keys, values))
    split = split_forget_retain(
        steps["episode"], mask, rule=cfg.pop("split", "ours"), min_retain_steps=64, seed=cfg.get("seed", 0)
    )
    a = agent.clone()
    t = time.perf_counter()
    try:
        unlearn(a, steps, split, UnlearningConfig(**cfg), progress=False)
        r = evaluate(a.policy, env_id, region, episodes=eps, seed=10042)
        rd = evaluate(a.policy, env_id, region, episodes=eps, seed=10042, deterministic=True)
        print(
            f"{dict(zip(keys, values))} -> frf {r.frf:.3f} ret {r.return_mean:.1f} x {r.obs_mean[0]:+.3f} | det frf {rd.frf:.3f} ret {rd.return_mean:.1f} ({time.perf_counter() - t:.0f}s) [{split.retain_source}]",
            flush=True,
        )
    except Exception as e:
        print(dict(zip(keys, values)), "ERROR", e, flush=True)
