"""Why input_edit edits what the policy sees: three one-parameter edits of high-occupancy agents, measured in the env.

    python benchmarks/input_edit_probe.py                      # CartPole: pool agents 43, 45, 49, 50
    python benchmarks/input_edit_probe.py --lunarlander        # LunarLander's shipped agent, the tilt

For each agent it evaluates (sampled actions, eval seed 10042) the agent with

- a bias on its action logits (``bias``: favour pushing left by ``b`` nats),
- the position it sees offset (``offset``: the first layer reads ``x[dim] + c``),
- and, on LunarLander, the angle it sees scaled (``gain``: it reads ``g·x[4]``),

and prints the FRF and the return of each. This is the measurement behind
``docs/env_budget.md``, "Why the input"; it is not a method and steps the env freely.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import git_commit, machine_line

from trl_unlearn.agents.agent import load_agent
from trl_unlearn.agents.evaluation import evaluate
from trl_unlearn.methods.input_edit import InputEdit, apply_edit

ROOT = Path(__file__).resolve().parent.parent
CARTPOLE = [
    ROOT / "trl_unlearn/pretrained/CartPole-v1-seed43-17b4cf4d42b8.pt",
    ROOT / "benchmarks/results/pool/agents/CartPole-v1-seed45-c821566aa222.pt",
    ROOT / "benchmarks/results/pool/agents/CartPole-v1-seed49-501k.pt",
    ROOT / "benchmarks/results/pool/agents/CartPole-v1-seed50-501k.pt",
]
LUNAR = ROOT / "trl_unlearn/pretrained/LunarLander-v3-seed42-fd17414ce09e.pt"


def with_logit_bias(agent, bias: float):
    edited = agent.clone()
    head = [m for m in edited.policy.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        head.bias += torch.tensor([bias / 2, -bias / 2])
    return edited


def measure(agent, env_id: str, region: str, episodes: int) -> str:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = evaluate(agent.policy, env_id, region, episodes=episodes, seed=10042, warn_unvisited=False)
    return f"FRF {result.frf:.3f} ± {result.frf_se:.3f}, return {result.return_mean:.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lunarlander", action="store_true")
    parser.add_argument("--episodes", type=int, default=None, help="per edit (CartPole 20, LunarLander 200)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"# {' '.join(sys.argv)} at {git_commit()} on {machine_line()}")
    if args.lunarlander:
        episodes = args.episodes or 200
        agent = load_agent(LUNAR)
        print(f"\n{LUNAR.name}, region |x[4]| > 0.2, {episodes} episodes per edit")
        print(f"  unedited: {measure(agent, 'LunarLander-v3', '|x[4]| > 0.2', episodes)}")
        for dim, name in ((4, "angle"), (5, "angular velocity")):
            for gain in (1.5, 2.0):
                edited = apply_edit(agent.clone(), InputEdit(dim, gain=gain))
                print(f"  {name} seen x{gain}: {measure(edited, 'LunarLander-v3', '|x[4]| > 0.2', episodes)}")
        return
    episodes = args.episodes or 20
    for path in CARTPOLE:
        agent = load_agent(path)
        print(f"\n{path.name}, region x[0] > 0, {episodes} episodes per edit")
        print(f"  unedited: {measure(agent, 'CartPole-v1', 'x[0] > 0', episodes)}")
        for bias in (0.5, 1.0):
            print(
                f"  logits +{bias} to the left: {measure(with_logit_bias(agent, bias), 'CartPole-v1', 'x[0] > 0', episodes)}"
            )
        for offset in (0.25, 0.5, 1.0, 1.5, 2.0, 3.0):
            edited = apply_edit(agent.clone(), InputEdit(0, offset=offset))
            print(f"  position seen +{offset}: {measure(edited, 'CartPole-v1', 'x[0] > 0', episodes)}")


if __name__ == "__main__":
    main()
