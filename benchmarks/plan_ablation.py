"""Why method=plan plans per view and plans the most likely actions apart: its parts, on the graph.

    python benchmarks/plan_ablation.py [--agent-seed 42] [--episodes 1000] [--region-cost 0.2] [--sharpness 30]

On the FourRooms agent of training seed ``--agent-seed`` (the shipped one by default; others
from the cache, trained by ``stage=pretrain``) and its stored episodes (collected into the
cache if absent), each variant of the plan is estimated on the stored states' graph
(:func:`trl_unlearn.methods.plan.graph_rollout`, the env's 400-step limit), before and after it
is distilled into the agent with plan's own settings:

- ``per state``: soft value iteration with a plan per state, as if the agent saw where it is;
- ``per view``: the plan shared by the states that look alike to the agent (``soft_plan``);
- ``per view, most likely``: the same plan's most likely actions;
- ``shipped``: the per-view plan with the separately planned most likely actions made its mode
  (``deterministic_plan``, ``with_most_likely``), what ``method=plan`` distils.

It measures as :func:`~trl_unlearn.methods.plan.graph_rollout` does, every action as the
policy has it (an action the data never showed counts as lost), and the start's most likely
actions among the stored ones; ``plan`` itself runs sampled actions over the stored ones and
bounds the share of episodes that leave them apart. Only ``shipped`` teaches the agent's own
policy where the plan leaves a view, as ``plan`` does.

docs/gridworlds.md quotes the output.
"""

from __future__ import annotations

import argparse
import dataclasses

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from trl_unlearn.app.config import compose
from trl_unlearn.app.pipeline import build_region
from trl_unlearn.envs.gridworlds import grid_features
from trl_unlearn.envs.vector import env_spec
from trl_unlearn.methods.objectives import RegionAvoidanceLoss
from trl_unlearn.methods.plan import (
    PlanConfig,
    StateGraph,
    _most_likely,
    _policy,
    _restricted,
    _Views,
    deterministic_plan,
    graph_rollout,
    soft_plan,
    with_most_likely,
)
from trl_unlearn.store.artefacts import default_cache_dir, get_agent, get_trajectories, load_shipped_agent
from trl_unlearn.store.trajectories import region_mask, stored_steps

ENV = "MiniGridFlat-FourRooms-v0"
HORIZON = 400


def distilled(agent, graph: StateGraph, target: torch.Tensor, config: PlanConfig) -> torch.Tensor:
    """The action probabilities at each state of a copy of ``agent`` distilled into ``target`` as plan does."""
    agent = agent.clone()
    acting = graph.known.any(-1)
    floor = 1e-6
    batch = TensorDict(
        {
            "observation": graph.observation[acting],
            "target_log_prob": ((target + floor) / (1 + floor * target.shape[-1])).log()[acting],
        },
        [int(acting.sum())],
    )
    loss_module = RegionAvoidanceLoss(agent.policy)
    optimizer = torch.optim.Adam(agent.module.parameters(), lr=config.lr)
    for _ in range(config.steps):
        loss = loss_module(batch)["loss_distill"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return _policy(agent, graph.observation)


def row(name: str, graph: StateGraph, policy: torch.Tensor, deterministic: bool) -> str:
    result = graph_rollout(graph, _most_likely(policy) if deterministic else policy, HORIZON)
    return (
        f"| {name} | {'most likely' if deterministic else 'sampled'} | {result['frf']:.3f} | {result['return']:.3f} | "
        f"{result['ended']:.3f} | {result['length']:.1f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent-seed", type=int, default=42)
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--region-cost", type=float, default=PlanConfig.region_cost)
    parser.add_argument("--sharpness", type=float, default=PlanConfig.sharpness)
    args = parser.parse_args()
    config = PlanConfig(region_cost=args.region_cost, sharpness=args.sharpness)
    if args.agent_seed == 42:
        agent = load_shipped_agent(ENV, seed=42)
    else:
        run = OmegaConf.to_object(
            compose(["env=fourrooms", f"base_seed={args.agent_seed}", "agent.total_frames=600000"])
        )
        agent, _ = get_agent(ENV, run.ppo(), args.agent_seed, cache_dir=default_cache_dir())
    buffer, _ = get_trajectories(agent, episodes=args.episodes, seed=0, cache_dir=default_cache_dir())
    steps = stored_steps(buffer)
    region = build_region(compose(["env=fourrooms"]).region.expr, env_spec(ENV), None)
    features = grid_features()
    state = [features[name] for name in config.state]
    graph = StateGraph.from_steps(steps, region_mask(steps, region), state, 690, agent.n_actions)
    prior = _policy(agent, graph.observation)
    settings = {"region_cost": config.region_cost, "sharpness": config.sharpness, "gamma": config.gamma}
    per_state_views = _Views.of(
        dataclasses.replace(graph, view=torch.arange(graph.view.numel())), prior, None
    )
    per_state = soft_plan(graph, per_state_views, **settings)
    views = _Views.of(graph, prior, None)
    per_view = soft_plan(graph, views, **settings)
    shipped = with_most_likely(per_view, deterministic_plan(graph, views, **settings), config.margin)
    shipped = torch.where(views.fixed[:, None], views.agent, shipped)
    distinct = int(graph.view.max()) + 1
    aliased = int((torch.bincount(graph.view)[graph.view] > 1).sum())
    print(
        f"agent of training seed {args.agent_seed}, region_cost {config.region_cost}, sharpness {config.sharpness}: "
        f"{graph.view.numel()} states stored, {distinct} distinct views "
        f"({aliased} states look like another to the agent), "
        f"{int(graph.known.sum())} of {graph.known.numel()} (state, action) pairs stored\n"
    )
    print("| plan | actions | FRF | return | episodes ended | steps per episode |")
    print("|---|---|---|---|---|---|")
    start = _restricted(prior, graph.known)
    print(row("start agent", graph, start, False))
    print(row("start agent", graph, start, True))
    for name, target in (
        ("per state", per_state),
        ("per view", per_view[views.index]),
        ("shipped", shipped[views.index]),
    ):
        for deterministic in (False, True):
            print(row(f"{name}, the plan", graph, target, deterministic))
        edited = distilled(agent, graph, target, config)
        for deterministic in (False, True):
            print(row(f"{name}, distilled", graph, edited, deterministic))


if __name__ == "__main__":
    main()
