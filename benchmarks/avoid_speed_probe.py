"""What issue 19 tried for a faster `avoid`, measured on the shipped agent 44's 1,000 stored episodes.

    python benchmarks/avoid_speed_probe.py fit                      # the critics' fit, as committed
    python benchmarks/avoid_speed_probe.py fit --standardise --lr 1e-2 --decay --steps 500
    python benchmarks/avoid_speed_probe.py lstd                     # avoid, its evaluation by LSTD-Q
    python benchmarks/avoid_speed_probe.py profile                  # where avoid's time goes
    PYTHONPATH=<a checkout of dd96d54> python benchmarks/avoid_speed_probe.py profile   # before

``fit`` regresses the critic ensemble on the Monte-Carlo targets as ``costs.fit_critics`` does,
optionally on standardised inputs with a linearly decaying learning rate, and prints at
checkpoints each member's held-out (out-of-bag episodes) MSE and the out-of-bag action skill
that avoid's evidence test reads (``costs.action_skill``: its mean, standard error and their ratio z).

``lstd`` runs ``avoid`` with its fitted Q evaluation replaced by least-squares temporal
differences on the critics' last hidden layer (an exact fixed point instead of 1,000 SGD
steps), and prints each round's estimates beside the Monte-Carlo truth for the start policy.
Neither is what ships: docs/speed.md says why, with the numbers this prints. ``profile`` runs the
shipped ``avoid`` under cProfile and prints the seconds of its parts.
"""

from __future__ import annotations

import argparse
import copy
import cProfile
import functools
import pstats
import time
from pathlib import Path

import torch

from trl_unlearn.agents.agent import policy_parameters
from trl_unlearn.behaviours.language import Region
from trl_unlearn.methods import avoid as avoid_module
from trl_unlearn.methods.avoid import AvoidanceConfig, costly_steps
from trl_unlearn.methods.critics import (
    CriticEnsemble,
    action_skill,
    bootstrap_pools,
    discounted_cost_to_go,
)
from trl_unlearn.store.artefacts import get_trajectories, load_shipped_agent
from trl_unlearn.store.trajectories import load_trajectories, region_mask, stored_steps

CHECKPOINTS = (100, 300, 500, 1000, 2000, 3000)


def store(cache: Path):
    agent = load_shipped_agent("CartPole-v1", 44)
    _, path = get_trajectories(agent, episodes=1000, seed=0, cache_dir=cache, progress=False)
    steps = stored_steps(load_trajectories(path))
    return agent, steps, region_mask(steps, Region("x[0] > 0"))


def targets(steps, in_region):
    observation = steps["observation"].clone()
    reward = steps["next", "reward"].reshape(-1).float()
    reward = reward / reward.abs().mean()
    cost = costly_steps(observation, in_region, 0.01).float()
    return observation, torch.stack(
        [discounted_cost_to_go(steps["episode"], steps["step"], s, 0.99) for s in (cost, reward)], -1
    )


def probe_fit(args) -> None:
    agent, steps, in_region = store(args.cache)
    observation, to_go = targets(steps, in_region)
    if args.standardise:
        observation = (observation - observation.mean(0)) / observation.std(0)
    action, episode = steps["action"].clone(), steps["episode"]
    pools = bootstrap_pools(episode, 5, seed=args.seed)
    out_of_bag = [~torch.isin(episode, episode[pool].unique()) for pool in pools]
    policy = policy_parameters(agent, steps["observation"]).exp()
    generator = torch.Generator().manual_seed(args.seed)
    critics = CriticEnsemble(4, 2, signals=2, hidden=64, members=5, seed=args.seed)
    optimizer = torch.optim.Adam(critics.parameters(), lr=args.lr)
    decay = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: 1.0 - step / args.steps if args.decay else 1.0
    )
    print("| steps | held-out MSE | action skill | se | z |\n|---|---|---|---|---|")
    for step in range(1, args.steps + 1):
        index = torch.stack(
            [pool[torch.randint(pool.numel(), (1024,), generator=generator)] for pool in pools]
        )
        q = critics(observation[index])
        taken = q.gather(-1, action[index][..., None, None].expand(*q.shape[:-1], 1)).squeeze(-1)
        optimizer.zero_grad()
        ((taken - to_go[index]) ** 2).mean((1, 2)).sum().backward()
        optimizer.step()
        decay.step()
        if step in CHECKPOINTS or step == args.steps:
            q = critics.predict(observation)
            taken = q.gather(-1, action[None, :, None, None].expand(5, -1, 2, 1)).squeeze(-1)
            mse = torch.stack([((taken[m] - to_go) ** 2)[out_of_bag[m]].mean() for m in range(5)]).mean()
            skill, se = action_skill(q[:, :, 0], action, to_go[:, 0], policy, episode, pools)
            print(f"| {step} | {mse:.5f} | {skill:.2e} | {se:.2e} | {skill / se:.1f} |", flush=True)


def _features(critics: CriticEnsemble, x: torch.Tensor) -> torch.Tensor:
    x = x.expand(critics.members, *x.shape)
    for weight, bias in zip(critics.weights[:-1], critics.biases[:-1], strict=True):
        x = torch.tanh(torch.baddbmm(bias, x, weight))
    return torch.cat([x, torch.ones_like(x[..., :1])], -1)


@torch.no_grad()
def lstd_evaluate(
    critics,
    observation,
    action,
    next_observation,
    signal,
    terminated,
    next_policy,
    pools,
    *,
    gamma,
    ridge,
    next_known=None,
    **_,
):
    """LSTD-Q on each member's last hidden layer, each step weighted by its count in the member's pool
    (for a region of the observation: a behaviour's known action cost, ``next_known``, is not handled)."""
    assert next_known is None
    members, signals, n_actions = critics.members, critics.signals, critics.n_actions
    width = n_actions * (critics.weights[-1].shape[1] + 1)
    weights = torch.stack([torch.bincount(pool, minlength=action.shape[0]) for pool in pools]).float()
    lhs = torch.zeros(members, width, width, dtype=torch.float64)
    rhs = torch.zeros(members, width, signals, dtype=torch.float64)
    continuing = 1.0 - terminated.float()
    for rows in torch.arange(action.shape[0]).split(32_768):
        now, after = _features(critics, observation[rows]), _features(critics, next_observation[rows])
        one_hot = torch.nn.functional.one_hot(action[rows], n_actions).float()
        taken = (one_hot.unsqueeze(-1) * now.unsqueeze(-2)).flatten(-2)
        after = (next_policy[rows].unsqueeze(-1) * after.unsqueeze(-2)).flatten(-2)
        weighted = (taken * weights[:, rows].unsqueeze(-1)).transpose(1, 2)
        lhs += (weighted @ (taken - gamma * continuing[rows].unsqueeze(-1) * after)).double()
        rhs += (weighted @ ((1.0 - gamma) * signal[rows])).double()
    scale = torch.diagonal(lhs, dim1=1, dim2=2).abs().mean(-1)[:, None, None]
    solution = torch.linalg.solve(lhs + ridge * scale * torch.eye(width, dtype=torch.float64), rhs).float()
    solution = solution.unflatten(1, (n_actions, -1)).permute(0, 2, 3, 1).flatten(-2)
    evaluated = copy.deepcopy(critics)
    evaluated.weights[-1].copy_(solution[:, :-1])
    evaluated.biases[-1].copy_(solution[:, -1:])
    return evaluated.eval()


def probe_lstd(args) -> None:
    agent, steps, in_region = store(args.cache)
    _, to_go = targets(steps, in_region)
    first = steps["step"] == 0
    print(
        f"Monte-Carlo start policy: occupancy {to_go[first, 0].mean():.3f}, return {to_go[first, 1].mean():.3f}"
    )
    if not args.fitted_q:
        avoid_module.evaluate_policy = functools.partial(lstd_evaluate, ridge=args.ridge)
    start = time.perf_counter()
    result = avoid_module.avoid(
        agent.clone(), steps, in_region, AvoidanceConfig(seed=args.seed), progress=False
    )
    print(
        f"avoid: {time.perf_counter() - start:.1f} s, rounds kept {result.rounds_kept}, declined: {result.declined}"
    )
    for record in result.rounds:
        print(
            f"round {record['round']}: start occupancy {record.get('start_occupancy')}, "
            f"return {record.get('start_return')}, occupancy change {record.get('fqe_occupancy_change', 0):+.4f} "
            f"± {record.get('fqe_occupancy_change_se', 0):.4f}, return change {record.get('fqe_return_change', 0):+.4f} "
            f"± {record.get('fqe_return_change_se', 0):.4f}, kept {record.get('kept')}"
        )


PARTS = {
    "fitted Q evaluation": "evaluate_policy",
    "Monte-Carlo fit": "fit_critics",
    "ensemble predictions": "predict",
    "edit temperature": "edit_target",
    "policy log-probabilities": "policy_parameters",
}


def probe_profile(args) -> None:
    agent, steps, in_region = store(args.cache)
    profile = cProfile.Profile()
    profile.enable()
    start = time.perf_counter()
    avoid_module.avoid(agent.clone(), steps, in_region, AvoidanceConfig(seed=args.seed), progress=False)
    total = time.perf_counter() - start
    profile.disable()
    stats = pstats.Stats(profile).stats
    print(f"| part | calls | seconds |\n|---|---|---|\n| avoid, in all | 1 | {total:.1f} |")
    for label, function in PARTS.items():
        calls, seconds = 0, 0.0
        for (path, _, name), (_, primitive, _, cumulative, _) in stats.items():
            if name == function and "trl_unlearn" in path:
                calls, seconds = calls + primitive, seconds + cumulative
        print(f"| {label} | {calls} | {seconds:.1f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("probe", choices=("fit", "lstd", "profile"))
    parser.add_argument("--cache", type=Path, default=Path("~/.cache/trl_unlearn").expanduser())
    parser.add_argument("--seed", type=int, default=42)
    parser.add_argument("--steps", type=int, default=3000, help="fit: regression steps")
    parser.add_argument("--lr", type=float, default=1e-3, help="fit: Adam's (first) learning rate")
    parser.add_argument("--decay", action="store_true", help="fit: the learning rate falls linearly to zero")
    parser.add_argument("--standardise", action="store_true", help="fit: inputs in units of their spread")
    parser.add_argument(
        "--ridge", type=float, default=1e-3, help="lstd: ridge, in units of the mean diagonal"
    )
    parser.add_argument("--fitted-q", action="store_true", help="lstd: run the committed fitted Q evaluation")
    args = parser.parse_args()
    torch.set_num_threads(1)
    {"fit": probe_fit, "lstd": probe_lstd, "profile": probe_profile}[args.probe](args)


if __name__ == "__main__":
    main()
