"""One stored-data edit from Python, measured: what ``avoid`` did, what it estimated, and the truth.

    python benchmarks/avoid_probe.py AGENT.pt [--region 'x[2] > 0.01'] [--set rounds=1 kl_budget=0.05]

Collects (or reuses from the cache) the agent's 1,000 stored episodes, runs :func:`avoid`
with the default :class:`AvoidanceConfig` (overridden by ``--set``), and evaluates the
agent before and after on ``--episodes`` episodes per action mode. Prints one JSON line:
FRF and return before/after in both modes, the rounds kept, the out-of-bag action skill,
the per-round estimates and any warning. This is how the do-no-harm checks in
docs/do_no_harm.md were probed on the tuning agents; the held-out check is
benchmarks/heldout.sh.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from dataclasses import fields
from pathlib import Path

import torch

from trl_unlearn.agents.agent import load_agent
from trl_unlearn.agents.evaluation import evaluate
from trl_unlearn.behaviours.language import Region
from trl_unlearn.methods.avoid import AvoidanceConfig, AvoidanceWarning, avoid
from trl_unlearn.store.artefacts import default_cache_dir, get_trajectories
from trl_unlearn.store.trajectories import region_mask, stored_steps


def parse_settings(pairs: list[str]) -> dict:
    types = {f.name: f.type for f in fields(AvoidanceConfig)}
    settings = {}
    for pair in pairs:
        key, value = pair.split("=", 1)
        settings[key] = (int if types[key] in (int, "int") else float)(value)
    return settings


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("agent", type=Path)
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--region", default="x[0] > 0")
    parser.add_argument("--neighbourhood", default=None, help="where the edit may act (default: everywhere)")
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes per action mode")
    parser.add_argument("--seed", type=int, default=42)
    parser.add_argument("--set", nargs="*", default=[], help="AvoidanceConfig fields, as name=value")
    args = parser.parse_args()
    torch.set_num_threads(1)
    agent = load_agent(args.agent, env_id=args.env)
    buffer, _ = get_trajectories(agent, episodes=1000, seed=0, cache_dir=default_cache_dir(), progress=False)
    steps = stored_steps(buffer)
    region = Region(args.region)
    editable = region_mask(steps, Region(args.neighbourhood)) if args.neighbourhood else None
    config = AvoidanceConfig(seed=args.seed, **parse_settings(args.set))

    def measure(current) -> dict:
        return {
            mode: evaluate(
                current.policy,
                args.env,
                region,
                episodes=args.episodes,
                seed=10_000 + args.seed,
                deterministic=mode == "deterministic",
            )
            for mode in ("sampled", "deterministic")
        }

    before = measure(agent)
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", AvoidanceWarning)
        result = avoid(
            agent.clone(), steps, region_mask(steps, region), config, progress=False, editable=editable
        )
    seconds = time.perf_counter() - start
    after = measure(result.agent)
    line = {
        "agent": args.agent.name,
        "region": args.region,
        "seed": args.seed,
        "set": args.set,
        "avoid_s": round(seconds, 1),
        **{
            mode: {
                "frf": [round(before[mode].frf, 3), round(after[mode].frf, 3)],
                "frf_se": [round(before[mode].frf_se, 3), round(after[mode].frf_se, 3)],
                "return": [round(before[mode].return_mean, 1), round(after[mode].return_mean, 1)],
            }
            for mode in before
        },
        **result.summary(),
        "warnings": [str(w.message) for w in caught if issubclass(w.category, AvoidanceWarning)],
    }
    print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
