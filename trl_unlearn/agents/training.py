"""PPO with TorchRL: pre-training, fine-tuning with a shaped reward, retraining.

The loop is CleanRL's shape written with TorchRL parts: batches from a collector
over a vectorised env (``trl_unlearn.agents.collection``), ``GAE`` on the whole batch,
then epochs of ``ClipPPOLoss`` over minibatches taken by slicing the flat batch
with a permutation. Slicing one TensorDict is much cheaper than a replay buffer's
per-sample machinery, and that update is where PPO spends its time on a CPU (see
``benchmarks/RESULTS.md``).
"""

from __future__ import annotations

import copy
import hashlib
import logging
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch.distributions import Categorical
from torchrl.envs import EnvBase
from torchrl.modules import ActorValueOperator, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from trl_unlearn.agents.agent import WEIGHT_BOUND, Agent, atomic_save, unsound
from trl_unlearn.agents.collection import make_collector, policy_sampler
from trl_unlearn.common.errors import UserError, raise_if_interrupted
from trl_unlearn.common.progress import progress_bar
from trl_unlearn.common.threads import library_entry_point
from trl_unlearn.common.validation import (
    BOOL,
    DISCOUNT,
    NONNEGATIVE,
    POSITIVE,
    POSITIVE_INT,
    UNIT,
    checked_config,
    integers,
    setting,
    up_to,
)

__all__ = ["PPOConfig", "TrainingResult", "train_ppo"]

log = logging.getLogger("trl_unlearn")

# A batch's frames, and a minibatch's: 2**20 frames of the largest observations here (MuJoCo's) is a few
# hundred MB of tensors, where 1e9 asked for 16 GB and ended in the allocator's error.
MAX_BATCH = 2**20


@dataclass
class PPOConfig:
    """The paper's PPO hyper-parameters (its Experimental Setup section); ``conf/agent/ppo.yaml``."""

    total_frames: int = setting(500_000, POSITIVE_INT)
    """environment frames in all"""
    frames_per_batch: int = setting(2048, integers(1, MAX_BATCH))
    """frames collected per update, a multiple of num_envs"""
    num_envs: int = setting(8, integers(1, 1024))
    """sub-environments stepped together"""
    epochs: int = setting(10, POSITIVE_INT)
    """passes over each batch"""
    minibatch_size: int = setting(64, integers(1, MAX_BATCH))
    """frames per gradient step"""
    lr: float = setting(3e-4, up_to(1.0))
    """Adam's learning rate (above 1 the first updates leave the policy's probabilities NaN)"""
    gamma: float = setting(0.99, DISCOUNT)
    """discount"""
    gae_lambda: float = setting(0.95, UNIT)
    """GAE's lambda"""
    clip_epsilon: float = setting(0.2, POSITIVE)
    """the surrogate's clip"""
    entropy_coeff: float = setting(0.01, NONNEGATIVE)
    """weight of the entropy bonus"""
    critic_coeff: float = setting(0.5, NONNEGATIVE)
    """weight of the value loss"""
    max_grad_norm: float = setting(0.5, POSITIVE)
    """gradient clipping norm"""
    normalize_advantage: bool = setting(True, BOOL)
    """standardise advantages per minibatch"""
    compile: bool = setting(False, BOOL)
    """torch.compile the minibatch loss: ~1.8x faster updates (benchmarks/RESULTS.md), needs a C++ compiler;
    compiled kernels round differently, so it trains another agent from the same seed (agent_fingerprint says so)"""


@dataclass
class TrainingResult:
    agent: Agent
    env_steps: int
    gradient_steps: int
    wall_time_s: float


# Called after each batch with (frames so far, agent); returning True stops training.
BatchCallback = Callable[[int, Agent], "bool | None"]


@library_entry_point
def train_ppo(
    agent: Agent,
    env: EnvBase,
    config: PPOConfig,
    *,
    seed: int,
    on_batch: BatchCallback | None = None,
    checkpoint_path: Path | None = None,
    checkpoint_every: int = 50_000,
    progress: bool = True,
    description: str = "PPO",
    update_observation_scale: bool = False,
) -> TrainingResult:
    """Train ``agent`` in place with PPO on ``env`` for ``config.total_frames`` frames.

    With ``update_observation_scale``, an agent with an
    :class:`~trl_unlearn.agents.agent.ObservationScaler` (a continuous-action one) merges each
    batch's observations into its statistics after that batch's update (pre-training and
    retraining do; fine-tuning keeps the agent's scaling).

    ``env`` may be a ``TransformedEnv`` (for instance with a reward-shaping
    transform); the loss then sees the transformed reward. With
    ``checkpoint_path``, the agent, optimiser and frame count are saved every
    ``checkpoint_every`` frames, and a checkpoint found there at start is resumed.
    """
    config = checked_config(config, PPOConfig, "train_ppo")
    torch.manual_seed(seed)
    loss_module = _ppo_loss(*_loss_operators(agent), config)
    advantage_module = GAE(
        gamma=config.gamma, lmbda=config.gae_lambda, value_network=agent.value, average_gae=False
    )
    minibatch_loss = _minibatch_loss(loss_module, compile=config.compile)
    scaler = agent.observation_scaler if update_observation_scale else None
    parameters = list(loss_module.parameters())
    # The fused CPU kernel takes ~0.1 ms off each of the ~25K minibatch steps of a run.
    optimizer = torch.optim.Adam(agent.module.parameters(), lr=config.lr, fused=True)
    frames_done, gradient_steps = 0, 0
    state = _read_checkpoint(checkpoint_path)
    same_run = state is not None and state["config"] == asdict(config) and state["seed"] == seed
    if same_run and _resume(state, agent, optimizer, Path(checkpoint_path)):
        frames_done, gradient_steps = state["frames"], state["gradient_steps"]
        log.info(
            "resuming %s from its checkpoint at frame %d (%s)", description, frames_done, checkpoint_path
        )
    remaining = config.total_frames - frames_done
    start = time.perf_counter()
    if remaining <= 0:
        return TrainingResult(agent, frames_done, gradient_steps, 0.0)

    env.set_seed(seed + frames_done)
    collector = make_collector(env, agent, frames_per_batch=config.frames_per_batch, total_frames=remaining)
    last_checkpoint = frames_done
    bar = progress_bar(
        total=config.total_frames, initial=frames_done, unit="frame", desc=description, enabled=progress
    )
    try:
        for batch in collector:
            raise_if_interrupted()
            frames_done += batch.numel()
            gradient_steps += _update(batch, minibatch_loss, advantage_module, optimizer, parameters, config)
            if scaler is not None:
                scaler.update(batch["observation"])
            collector.update_policy_weights_()
            bar.update(batch.numel())
            if on_batch is not None and on_batch(frames_done, agent):
                break
            if checkpoint_path is not None and frames_done - last_checkpoint >= checkpoint_every:
                _save_checkpoint(checkpoint_path, agent, optimizer, config, seed, frames_done, gradient_steps)
                last_checkpoint = frames_done
    finally:
        collector.shutdown()
        bar.close()
    return TrainingResult(agent, frames_done, gradient_steps, time.perf_counter() - start)


_PPO_KEYS = ("observation", "action", "action_log_prob", "advantage", "value_target")


class ClipPPOLossTerms(ClipPPOLoss):
    """``ClipPPOLoss`` that returns its loss terms only: ``loss_objective``, ``loss_entropy``, ``loss_critic``.

    The same arithmetic in the same order as ``ClipPPOLoss.forward`` (bit for bit, loss and
    gradients: ``tests/test_training.py``), without the diagnostics that forward also computes
    at every minibatch (ESS, clip fraction, approximate KL, largest and mean ratio): they were
    about 0.4 of its 1.1 ms on a CartPole minibatch of 64, and nothing here reads them.
    """

    @property
    def out_keys(self):
        return ["loss_objective", *(["loss_entropy"] if self.entropy_bonus else []), "loss_critic"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = tensordict.clone(False)
        advantage = tensordict.get(self.tensor_keys.advantage, None)
        if advantage is None:
            raise KeyError(f"the key {self.tensor_keys.advantage} was not found in the input tensordict")
        advantage = self._maybe_normalize_advantage(advantage, tensordict, update_norm=False)
        log_weight, dist, _, log_is_weight = self._log_weight(tensordict, adv_shape=advantage.shape[:-1])
        behaviour_log_weight = log_weight if log_is_weight is None else log_weight + log_is_weight
        clipped_log_weight = log_weight.clamp(*self._clip_bounds)
        if log_is_weight is not None:
            clipped_log_weight = clipped_log_weight + log_is_weight
        gains = torch.stack(
            [behaviour_log_weight.exp() * advantage, clipped_log_weight.exp() * advantage], -1
        )
        terms = {"loss_objective": -gains.min(dim=-1).values}
        if self.entropy_bonus:
            entropy = self._get_entropy(dist, adv_shape=advantage.shape[:-1])
            terms["loss_entropy"] = self._weighted_loss_entropy(entropy)
        if self._has_critic:
            terms["loss_critic"] = self.loss_critic(tensordict)[0]
        out = TensorDict(
            {name: self._reduce_loss(value, tensordict).squeeze(-1) for name, value in terms.items()}
        )
        self._clear_weakrefs(tensordict, out, "actor_network_params", "critic_network_params")
        return out


class _CategoricalActor(TensorDictModuleBase):
    """``make_agent``'s actor for the loss: the same trunk and head modules, called on plain tensors.

    ``ClipPPOLoss`` needs only ``get_dist``; ``agent.policy`` gives the same distribution through
    three ``TensorDictModule`` layers, whose bookkeeping was about 0.1 of a CartPole minibatch step
    (the arithmetic is the same, bit for bit: ``tests/test_training.py``).
    """

    def __init__(self, trunk: torch.nn.Module, head: torch.nn.Module) -> None:
        super().__init__()
        self.trunk, self.head = trunk, head
        self.in_keys, self.out_keys = ["observation"], ["logits"]

    def get_dist(self, tensordict: TensorDictBase) -> Categorical:
        return Categorical(logits=self.head(self.trunk(tensordict.get("observation"))))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict.set("logits", self.head(self.trunk(tensordict.get("observation"))))


class _Critic(TensorDictModuleBase):
    """``make_agent``'s critic for the loss, as :class:`_CategoricalActor` is its actor."""

    def __init__(self, trunk: torch.nn.Module, head: torch.nn.Module) -> None:
        super().__init__()
        self.trunk, self.head = trunk, head
        self.in_keys, self.out_keys = ["observation"], ["state_value"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict.set("state_value", self.head(self.trunk(tensordict.get("observation"))))


def _loss_operators(agent: Agent) -> tuple[TensorDictModuleBase, TensorDictModuleBase]:
    """The actor and critic the PPO loss runs: plain-tensor views of a ``make_agent`` network, else
    ``agent.policy`` and ``agent.value`` as they are (a Box-action agent, a user's own actor)."""
    # The policy's shape is the one the collection's sampler reads; the critic must hang off its trunk.
    sampler = policy_sampler(agent.policy)
    value = agent.module.module[-1] if isinstance(agent.module, ActorValueOperator) else None
    if sampler is not None and isinstance(value, ValueOperator) and value.in_keys == ["hidden"]:
        return _CategoricalActor(sampler.trunk, sampler.policy_head), _Critic(sampler.trunk, value.module)
    return agent.policy, agent.value


def _ppo_loss(
    policy: TensorDictModuleBase, value: TensorDictModuleBase, config: PPOConfig
) -> ClipPPOLossTerms:
    return ClipPPOLossTerms(
        policy,
        value,
        clip_epsilon=config.clip_epsilon,
        entropy_coeff=config.entropy_coeff,
        critic_coeff=config.critic_coeff,
        loss_critic_type="l2",
        normalize_advantage=config.normalize_advantage,
        # Parameters held functionally cost ~1 ms per minibatch in to_module();
        # PPO here owns its agent, so plain modules are enough.
        functional=False,
        log_explained_variance=False,  # a diagnostic nobody reads here, computed per minibatch
        # A TanhNormal has no closed-form entropy: ClipPPOLoss would sample it at every minibatch.
        entropy_bonus=config.entropy_coeff > 0,
    )


def _minibatch_loss(
    loss_module: ClipPPOLossTerms, *, compile: bool
) -> Callable[[TensorDictBase], torch.Tensor]:
    def total_loss(minibatch: TensorDictBase) -> torch.Tensor:
        losses = loss_module(minibatch)
        total = losses["loss_objective"] + losses["loss_critic"]
        return total + losses["loss_entropy"] if "loss_entropy" in losses.keys() else total

    if not compile:
        return total_loss
    if not any(shutil.which(name) for name in (os.environ.get("CXX", "g++"), "g++", "c++", "clang++")):
        raise UserError(
            "agent.compile=true needs a C++ compiler for torch.compile on a CPU (g++ or clang++ on PATH); "
            "install one or set agent.compile=false"
        )
    return torch.compile(total_loss)


def _update(
    batch: TensorDictBase,
    minibatch_loss: Callable[[TensorDictBase], torch.Tensor],
    advantage_module: GAE,
    optimizer: torch.optim.Optimizer,
    parameters: list[torch.Tensor],
    config: PPOConfig,
) -> int:
    with torch.no_grad():
        advantage_module(batch)
    # Only the entries ClipPPOLoss reads: indexing fewer tensors per minibatch.
    flat = batch.reshape(-1).select(*_PPO_KEYS)
    n = flat.shape[0]
    steps = 0
    for _ in range(config.epochs):
        # One gather per epoch; each minibatch is then a slice (a view), not a gather.
        shuffled = flat[torch.randperm(n)]
        for start in range(0, n, config.minibatch_size):
            minibatch = shuffled[start : start + config.minibatch_size]
            loss = minibatch_loss(minibatch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(parameters, config.max_grad_norm, foreach=True)
            optimizer.step()
            steps += 1
    return steps


_CHECKPOINT_KEYS = {
    "config": dict,
    "seed": int,
    "frames": int,
    "gradient_steps": int,
    "module": dict,
    "optimizer": dict,
    "torch_rng": torch.Tensor,
}


def checkpoint_hash(state: dict) -> str:
    """sha256 of everything a checkpoint holds but its own hash: names, plain values and tensor bytes.

    One flipped bit in a weight, the optimiser's moments or the frame count changes it.
    """
    digest = hashlib.sha256()

    def feed(value: Any) -> None:
        if isinstance(value, torch.Tensor):
            tensor = value.detach().cpu().contiguous()
            digest.update(f"tensor|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
            digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
        elif isinstance(value, dict):
            digest.update(f"dict|{len(value)}|".encode())
            # The optimiser's state is keyed by parameter index (ints), the rest by names.
            for key in sorted(value, key=repr):
                digest.update(f"{key!r}=".encode())
                feed(value[key])
        elif isinstance(value, list | tuple):
            digest.update(f"{type(value).__name__}|{len(value)}|".encode())
            for item in value:
                feed(item)
        else:
            digest.update(f"{type(value).__name__}|{value!r}|".encode())

    feed({key: value for key, value in state.items() if key != "content_hash"})
    return digest.hexdigest()


def _damage(state: Any) -> str | None:
    """What is wrong with a loaded checkpoint, or None when it is whole and its hash vouches for it."""
    if not isinstance(state, dict):
        return f"it holds a {type(state).__name__}, not a checkpoint"
    for key, kind in _CHECKPOINT_KEYS.items():
        if not isinstance(state.get(key), kind) or isinstance(state.get(key), bool):
            return f"its {key!r} is missing or not a {kind.__name__}"
    if state.get("content_hash") != checkpoint_hash(state):
        return "its content does not match its saved hash"
    for name, tensor in state["module"].items():
        if not isinstance(tensor, torch.Tensor):
            return f"its weight {name} is not a tensor"
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            return f"its weight {name} holds NaN or inf"
    # A hash vouches for the file, not for what was written into it before hashing.
    total = state["config"].get("total_frames")
    if (
        state["frames"] < 0
        or (isinstance(total, int) and state["frames"] > total)
        or state["gradient_steps"] < 0
    ):
        return (
            f"its frame count {state['frames']} (or gradient steps {state['gradient_steps']}) is out of range"
        )
    batch = state["config"].get("frames_per_batch")
    if isinstance(batch, int) and batch > 0 and state["frames"] % batch:
        return f"its frame count {state['frames']} is not a whole number of batches of {batch}"
    moments = state["optimizer"].get("state", {})
    if not _finite(moments):
        return "its optimiser's moments hold NaN or inf"
    # One rule for what training never comes near: no weight (checked by _resume, agents.unsound) and no
    # Adam moment past WEIGHT_BOUND (gradients are clipped to max_grad_norm, so the moments stay far below
    # it). A finite 3e38 first moment over a zero second one makes the first step's update inf.
    for name, tensor in _moment_tensors(moments).items():
        if tensor.is_floating_point() and tensor.numel() and float(tensor.abs().max()) > WEIGHT_BOUND:
            return f"its optimiser's moment {name} holds {float(tensor.abs().max()):.3g}, past {WEIGHT_BOUND:.0e}"
    for entry in moments.values() if isinstance(moments, dict) else ():
        squares, step = (
            entry.get(key) if isinstance(entry, dict) else None for key in ("exp_avg_sq", "step")
        )
        if isinstance(squares, torch.Tensor) and bool((squares < 0).any()):
            return "its optimiser's second moments are negative"
        if isinstance(step, torch.Tensor) and bool(((step < 0) | (step != step.round())).any()):
            return "its optimiser's step count is negative or not a whole number"
    for group in state["optimizer"].get("param_groups", []):
        lr = group.get("lr") if isinstance(group, dict) else None
        if isinstance(lr, bool) or not isinstance(lr, int | float) or not 0 < lr <= 1:
            return f"its optimiser's step size {lr!r} is not in (0, 1]"
    return None


def _moment_tensors(moments: Any) -> dict[str, torch.Tensor]:
    """The optimiser state's first and second moments, by ``<index>.<name>`` (its step counts aside)."""
    found = {}
    for index, entry in moments.items() if isinstance(moments, dict) else ():
        for key in ("exp_avg", "exp_avg_sq"):
            tensor = entry.get(key) if isinstance(entry, dict) else None
            if isinstance(tensor, torch.Tensor):
                found[f"{index}.{key}"] = tensor
    return found


def _finite(value: Any) -> bool:
    """Whether every floating-point tensor and number in a nest of dicts and lists is finite."""
    if isinstance(value, torch.Tensor):
        return not value.is_floating_point() or bool(torch.isfinite(value).all())
    if isinstance(value, dict):
        return all(_finite(item) for item in value.values())
    if isinstance(value, list | tuple):
        return all(_finite(item) for item in value)
    return not isinstance(value, float) or math.isfinite(value)


def set_aside_checkpoint(path: Path, reason: str) -> str | None:
    """Move a checkpoint out of the way (:func:`_set_aside`); the name it now has, or None where it was removed."""
    return _set_aside(path, reason, then="a rerun trains from the start")


def _set_aside(path: Path, reason: str, then: str = "training from the start") -> str | None:
    """Move a damaged checkpoint out of the way under a name of its own, so no rerun trips on it again."""
    aside = path.with_name(f"{path.name}.damaged")
    number = 1
    while aside.exists():
        number += 1
        aside = path.with_name(f"{path.name}.damaged{number}")
    try:
        os.replace(path, aside)
    except OSError:
        path.unlink(missing_ok=True)
        aside = None
    log.warning(
        "the checkpoint %s is damaged (%s): %s; %s",
        path,
        reason,
        f"set aside as {aside.name}" if aside is not None else "removed",
        then,
    )
    return None if aside is None else aside.name


def _read_checkpoint(path: Path | None) -> dict | None:
    """The checkpoint at ``path`` if it is whole and its hash vouches for it, else None.

    Only tensors and plain values are read (it cannot run code). A damaged one is set
    aside (:func:`_set_aside`): it is never resumed, and training starts over.
    """
    if path is None or not Path(path).is_file():
        return None
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:
        _set_aside(path, f"unreadable: {type(error).__name__}")
        return None
    reason = _damage(state)
    if reason is not None:
        _set_aside(path, reason)
        return None
    return state


def _resume(state: dict, agent: Agent, optimizer: torch.optim.Optimizer, path: Path) -> bool:
    """Load a vouched-for checkpoint into ``agent`` and ``optimizer``; False (both as they were) if it does not fit them."""
    module_before = {name: tensor.clone() for name, tensor in agent.module.state_dict().items()}
    optimizer_before = copy.deepcopy(optimizer.state_dict())
    # The optimiser's settings are this run's (betas, eps, weight decay...), not whatever the file says.
    settings = [
        {k: v for k, v in group.items() if k != "params"} for group in optimizer_before["param_groups"]
    ]
    saved = [
        {k: v for k, v in group.items() if k != "params"} if isinstance(group, dict) else group
        for group in state["optimizer"].get("param_groups", [])
    ]
    if saved != settings:
        _set_aside(path, "its optimiser's settings are not this run's")
        return False
    try:
        agent.module.load_state_dict(state["module"])
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        problem = unsound(agent)
        if problem is not None:
            raise ValueError(problem)
    except (RuntimeError, KeyError, TypeError, ValueError) as error:
        agent.module.load_state_dict(module_before)
        optimizer.load_state_dict(optimizer_before)
        _set_aside(path, f"it does not fit this agent: {type(error).__name__}: {error}"[:200])
        return False
    return True


def _save_checkpoint(
    path: Path,
    agent: Agent,
    optimizer: torch.optim.Optimizer,
    config: PPOConfig,
    seed: int,
    frames: int,
    gradient_steps: int,
) -> None:
    problem = unsound(agent)
    if problem is not None:
        # Never a checkpoint a rerun would resume into the same dead end, and no more frames spent on it:
        # the checkpoint it came from (a finite one that still sent training here) is set aside.
        if Path(path).exists():
            _set_aside(
                Path(path),
                f"training from it made the agent unusable by frame {frames}",
                then="the run stops",
            )
        raise UserError(
            f"training made the agent unusable by frame {frames} ({problem}); its checkpoint was set aside, so "
            "a rerun trains from the start; if it happens again, lower agent.lr"
        )
    state = {
        "config": asdict(config),
        "seed": seed,
        "frames": frames,
        "gradient_steps": gradient_steps,
        "module": agent.module.state_dict(),
        "optimizer": optimizer.state_dict(),
        "torch_rng": torch.get_rng_state(),
    }
    state["content_hash"] = checkpoint_hash(state)
    atomic_save(state, Path(path))
