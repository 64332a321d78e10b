"""Is the behaviour really gone? Audits of an unlearned agent, run on a run folder.

    python -m trl_unlearn.check.audit membership <run dir>
    python -m trl_unlearn.check.audit distance <run dir> --reference <retrain run dir>
    python -m trl_unlearn.check.audit relearn <run dir> [--reference <retrain run dir>] [--budget 50000]

Each writes its result into ``<run dir>/audit.json`` (merged with earlier audits),
which ``python -m trl_unlearn.report`` shows beside the paper's metrics.

- **membership**: can an attacker tell the forget-set steps the method saw (the
  stored in-region steps) from in-region steps of fresh episodes of the original
  agent, by the unlearned policy's log-probability of the action taken? ROC AUC with
  a bootstrap 95% interval; 0.5 means no trace. The original agent scores 0.5 by
  construction (its stored trajectories were collected after training), so an AUC
  away from 0.5 is a fingerprint the unlearning itself left on the forget set.
- **distance**: KL and total variation between the unlearned policy and a reference
  that never learned the behaviour (a ``retrain`` run's agent), on stored in-region
  states and on out-of-region states, as supervised suites compare to a retrained model.
- **relearn**: PPO on the *original* reward from the unlearned agent until the FRF
  is back half-way to the original agent's (or the budget runs out): more frames
  means the behaviour is more deeply removed. The same attack on the original agent
  (0 frames: it starts there) and, with ``--reference``, on the never-learned agent
  give the scale.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from trl_unlearn.agents.agent import Agent, load_agent, policy_parameters
from trl_unlearn.agents.evaluation import evaluate
from trl_unlearn.agents.rollouts import collect_episodes
from trl_unlearn.agents.training import PPOConfig, train_ppo
from trl_unlearn.behaviours.language import Behaviour, Region
from trl_unlearn.check.stats import roc_auc
from trl_unlearn.common.errors import UserError, command, end_process
from trl_unlearn.common.validation import MAX_COUNT
from trl_unlearn.envs.vector import make_env
from trl_unlearn.store.artefacts import default_cache_dir, get_trajectories, write_json
from trl_unlearn.store.trajectories import load_trajectories, region_mask, stored_steps

__all__ = ["main", "membership_inference", "policy_distance", "relearn_attack"]


@torch.no_grad()
def _log_probs(agent: Agent, observation: torch.Tensor) -> torch.Tensor:
    if agent.continuous:
        raise UserError(
            "the audit compares action probabilities of a Discrete policy; this agent acts in a Box "
            "(continuous actions), which the audit does not cover yet"
        )
    return policy_parameters(agent, observation)


def membership_inference(
    agent: Agent,
    seen_obs: torch.Tensor,
    seen_action: torch.Tensor,
    heldout_obs: torch.Tensor,
    heldout_action: torch.Tensor,
    *,
    resamples: int = 500,
    seed: int = 0,
) -> dict:
    """ROC AUC of log π(a|s) separating the seen steps from held-out ones, with a bootstrap interval."""
    score_seen = _log_probs(agent, seen_obs).gather(-1, seen_action.unsqueeze(-1)).squeeze(-1).numpy()
    score_held = _log_probs(agent, heldout_obs).gather(-1, heldout_action.unsqueeze(-1)).squeeze(-1).numpy()
    auc = roc_auc(score_seen, score_held)
    rng = np.random.default_rng(seed)
    draws = [
        roc_auc(rng.choice(score_seen, score_seen.size), rng.choice(score_held, score_held.size))
        for _ in range(resamples)
    ]
    low, high = np.quantile(draws, [0.025, 0.975])
    return {
        "auc": auc,
        "ci95": [float(low), float(high)],
        "seen": int(score_seen.size),
        "heldout": int(score_held.size),
        "score": "log_prob",
    }


def policy_distance(agent: Agent, reference: Agent, observation: torch.Tensor) -> dict:
    """Mean KL(reference ‖ agent) and total variation over the given states."""
    p, q = _log_probs(reference, observation), _log_probs(agent, observation)
    kl = (p.exp() * (p - q)).sum(-1)
    tv = 0.5 * (p.exp() - q.exp()).abs().sum(-1)
    return {"kl": float(kl.mean()), "tv": float(tv.mean()), "states": int(observation.shape[0])}


def relearn_attack(
    agent: Agent,
    env_id: str,
    region: Behaviour | Region,
    *,
    target_frf: float,
    budget: int,
    seed: int = 0,
    eval_episodes: int = 20,
) -> dict:
    """PPO on the env's own reward until the FRF reaches ``target_frf``; frames it took (or None)."""
    agent = agent.clone()
    curve = []

    def check(frames: int, current: Agent) -> bool:
        frf = evaluate(
            current.policy, env_id, region, episodes=eval_episodes, seed=seed, warn_unvisited=False
        ).frf
        curve.append({"frames": frames, "frf": frf})
        return frf >= target_frf

    start_frf = evaluate(
        agent.policy, env_id, region, episodes=eval_episodes, seed=seed, warn_unvisited=False
    ).frf
    curve.append({"frames": 0, "frf": start_frf})
    if start_frf >= target_frf:
        return {"frames_to_recover": 0, "target_frf": target_frf, "curve": curve}
    env = make_env(env_id, 8)
    train_ppo(agent, env, PPOConfig(total_frames=budget), seed=seed, on_batch=check, progress=False)
    env.close()
    recovered = curve[-1]["frf"] >= target_frf
    return {
        "frames_to_recover": curve[-1]["frames"] if recovered else None,
        "budget": budget,
        "target_frf": target_frf,
        "curve": curve,
    }


def _load_run(run_dir: Path) -> tuple[dict, Agent, Agent]:
    metrics_file = run_dir / "metrics.json"
    if not metrics_file.is_file():
        raise UserError(f"{run_dir} holds no metrics.json: audit a finished run folder")
    metrics = _read_json(metrics_file)
    try:
        env_id, agent_path = metrics["env"], metrics["agent"]["path"]
    except (KeyError, TypeError):
        raise UserError(
            f"{metrics_file} is not a finished run's metrics.json: rerun the run, then audit it"
        ) from None
    unlearned = load_agent(run_dir / "agent.pt", env_id=env_id)
    original = load_agent(agent_path, env_id=env_id)
    return metrics, unlearned, original


def _read_json(path: Path) -> dict:
    """A JSON object from disk, or one line (a damaged file, or one nested past Python's recursion limit)."""
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as error:
        raise UserError(
            f"{path} cannot be read as JSON ({type(error).__name__}); rerun what wrote it"
        ) from None
    if not isinstance(value, dict):
        raise UserError(f"{path} holds no JSON object; rerun what wrote it")
    return value


def _write(run_dir: Path, key: str, result: dict) -> None:
    path = run_dir / "audit.json"
    audits = _read_json(path) if path.is_file() else {}
    audits[key] = result
    write_json(audits, path)


def _stored_steps(metrics: dict, original: Agent):
    """The store the run unlearned from; for env methods, the base agent's default store."""
    if "data" in metrics:
        return stored_steps(load_trajectories(metrics["data"]["path"]))
    buffer, _ = get_trajectories(
        original, episodes=1000, seed=0, cache_dir=default_cache_dir(), progress=False
    )
    return stored_steps(buffer)


def _behaviour(metrics: dict) -> Behaviour:
    """The run's behaviour, with the feature names it was run with."""
    return Behaviour(metrics["region"], env_id=metrics["env"], features=metrics.get("features"))


def audit_membership(run_dir: Path, heldout_episodes: int = 100) -> dict:
    metrics, unlearned, original = _load_run(run_dir)
    region = _behaviour(metrics)
    steps = _stored_steps(metrics, original)
    seen = region_mask(steps, region)
    env = make_env(metrics["env"], 50, seed=987_654)
    fresh = collect_episodes(
        env, original.policy, heldout_episodes, seed=987_654, keys=("observation", "action")
    )
    env.close()
    held = region_mask(fresh, region)
    if not bool(held.any()) or not bool(seen.any()):
        raise UserError("no in-region steps to compare: the agent never enters the region")
    n = int(min(seen.sum(), held.sum(), 20_000))
    generator = torch.Generator().manual_seed(0)
    seen_index = seen.nonzero().squeeze(-1)[torch.randperm(int(seen.sum()), generator=generator)[:n]]
    held_index = held.nonzero().squeeze(-1)[torch.randperm(int(held.sum()), generator=generator)[:n]]
    args = (
        steps["observation"][seen_index],
        steps["action"][seen_index],
        fresh["observation"][held_index],
        fresh["action"][held_index],
    )
    result = {
        "unlearned": membership_inference(unlearned, *args),
        "original": membership_inference(original, *args),
    }
    _write(run_dir, "membership", result)
    return result


def audit_distance(run_dir: Path, reference_dir: Path) -> dict:
    metrics, unlearned, original = _load_run(run_dir)
    reference = load_agent(reference_dir / "agent.pt", env_id=metrics["env"])
    region = _behaviour(metrics)
    steps = _stored_steps(metrics, original)
    mask = region_mask(steps, region)
    result = {}
    for name, states in (("in_region", mask), ("retain", ~mask)):
        index = states.nonzero().squeeze(-1)[:50_000]
        if index.numel():
            observation = steps["observation"][index]
            result[name] = {
                "unlearned": policy_distance(unlearned, reference, observation),
                "original": policy_distance(original, reference, observation),
            }
    result["reference"] = str(reference_dir)
    _write(run_dir, "distance", result)
    return result


def audit_relearn(run_dir: Path, reference_dir: Path | None, budget: int) -> dict:
    metrics, unlearned, _ = _load_run(run_dir)
    region = _behaviour(metrics)
    frf_original, frf_unlearned = metrics["before"]["frf"], metrics["after"]["frf"]
    target = frf_unlearned + 0.5 * (frf_original - frf_unlearned)
    result = {
        "target_frf": target,
        "unlearned": relearn_attack(unlearned, metrics["env"], region, target_frf=target, budget=budget),
        "original": {"frames_to_recover": 0},
    }
    if reference_dir is not None:
        reference = load_agent(reference_dir / "agent.pt", env_id=metrics["env"])
        result["never_learned"] = relearn_attack(
            reference, metrics["env"], region, target_frf=target, budget=budget
        )
    _write(run_dir, "relearn", result)
    return result


def _budget(text: str) -> int:
    """``--budget``: a count of PPO frames, from 1 to :data:`MAX_COUNT`, or one line saying what it must be."""
    try:
        budget = int(text)
    except ValueError:
        budget = None
    if budget is None or not 1 <= budget <= MAX_COUNT:
        raise UserError(f"--budget {text} is not a number of PPO frames; give a whole number from 1 to {MAX_COUNT}")
    return budget


@command
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m trl_unlearn.check.audit", description=__doc__.splitlines()[0]
    )
    parser.add_argument("kind", choices=["membership", "distance", "relearn"])
    parser.add_argument("run", type=Path, help="a finished run folder")
    parser.add_argument("--reference", type=Path, help="a retrain run folder: the never-learned agent")
    parser.add_argument("--budget", default="50000", help="relearn: PPO frames at most")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        args.budget = _budget(args.budget)
        if args.kind == "membership":
            result = audit_membership(args.run)
        elif args.kind == "distance":
            if args.reference is None:
                raise UserError("the distance audit needs --reference <retrain run folder>")
            result = audit_distance(args.run, args.reference)
        else:
            result = audit_relearn(args.run, args.reference, args.budget)
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(json.dumps({k: v for k, v in result.items() if k != "curve"}, indent=2, default=str)[:4000])
    return 0


if __name__ == "__main__":
    end_process(main())
