"""The paper's actor-critic, and saving and loading agents with what made them.

The network is the paper's: a shared two-layer MLP (64 units, tanh) feeding a
policy head (logits of a categorical) and a value head. In TorchRL terms it is an
``ActorValueOperator``: the policy operator is a ``ProbabilisticActor`` writing
``action`` and ``action_log_prob``, the value operator writes ``state_value``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torch.distributions import Categorical
from torchrl.modules import ActorValueOperator, ProbabilisticActor, ValueOperator

from trl_unlearn import __version__
from trl_unlearn.errors import UserError

__all__ = ["Agent", "fingerprint", "load_agent", "make_agent", "save_agent", "weights_hash"]

log = logging.getLogger("trl_unlearn")

AGENT_FORMAT = 1


def _layer(n_in: int, n_out: int, gain: float) -> nn.Linear:
    # Orthogonal initialisation with small policy-head gain: the usual PPO recipe
    # (CleanRL, SB3); the paper does not say, and this is what trains CartPole reliably.
    layer = nn.Linear(n_in, n_out)
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


@dataclass
class Agent:
    """An actor-critic and the metadata that says what made it."""

    module: ActorValueOperator
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def policy(self) -> ProbabilisticActor:
        """The actor: ``observation -> action, action_log_prob`` (and ``logits``).

        ``module`` may also be a user's own actor (no critic), used as it is.
        """
        if isinstance(self.module, ActorValueOperator):
            return self.module.get_policy_operator()
        return self.module

    @property
    def value(self) -> TensorDictModule:
        """The critic: ``observation -> state_value``."""
        return self.module.get_value_operator()

    @property
    def obs_dim(self) -> int:
        return self.metadata["obs_dim"]

    @property
    def env_id(self) -> str:
        return self.metadata["env_id"]

    def content_hash(self) -> str:
        """The hash of the weights as they are now (:func:`weights_hash`): what the agent *is*."""
        return weights_hash(self.module.state_dict())

    def clone(self) -> Agent:
        copy = make_agent(
            self.metadata["env_id"], self.obs_dim, self.metadata["n_actions"], self.metadata["hidden"]
        )
        copy.module.load_state_dict(self.module.state_dict())
        copy.metadata = json.loads(json.dumps(self.metadata))
        return copy


def make_agent(env_id: str, obs_dim: int, n_actions: int, hidden: int = 64) -> Agent:
    """A freshly initialised agent for an env with ``obs_dim`` inputs and ``n_actions`` actions."""
    trunk = TensorDictModule(
        nn.Sequential(
            _layer(obs_dim, hidden, math.sqrt(2)),
            nn.Tanh(),
            _layer(hidden, hidden, math.sqrt(2)),
            nn.Tanh(),
        ),
        in_keys=["observation"],
        out_keys=["hidden"],
    )
    policy_head = TensorDictModule(_layer(hidden, n_actions, 0.01), in_keys=["hidden"], out_keys=["logits"])
    policy = ProbabilisticActor(
        policy_head,
        in_keys=["logits"],
        distribution_class=Categorical,
        return_log_prob=True,
    )
    value = ValueOperator(_layer(hidden, 1, 1.0), in_keys=["hidden"])
    module = ActorValueOperator(trunk, policy, value)
    metadata = {"env_id": env_id, "obs_dim": obs_dim, "n_actions": n_actions, "hidden": hidden}
    return Agent(module, metadata)


def fingerprint(config: dict[str, Any]) -> str:
    """A short stable hash of the settings that decide an artefact's content."""
    text = json.dumps(config, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def weights_hash(state_dict: dict[str, torch.Tensor]) -> str:
    """sha256 of every tensor's name, dtype, shape and bytes, in name order.

    Two agents with this hash act identically, whatever their metadata says;
    one changed bit changes it.
    """
    digest = hashlib.sha256()
    for name in sorted(state_dict):
        tensor = state_dict[name].detach().cpu().contiguous()
        digest.update(f"{name}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def atomic_save(obj: Any, path: Path) -> None:
    """``torch.save`` to a temporary file in the same folder, then rename over ``path``.

    A crash leaves either the old file or the new one, never half of one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as tmp:
            torch.save(obj, tmp)
            tmp.flush()
            os.fsync(tmp.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise


def save_agent(agent: Agent, path: str | Path) -> Path:
    """Write the agent's weights, their hash and metadata to ``path`` atomically."""
    path = Path(path)
    state_dict = agent.module.state_dict()
    payload = {
        "format": AGENT_FORMAT,
        "library_version": __version__,
        "metadata": agent.metadata,
        "state_dict": state_dict,
        "content_hash": weights_hash(state_dict),
    }
    atomic_save(payload, path)
    return path


def load_agent(
    path: str | Path, *, env_id: str | None = None, obs_dim: int | None = None, n_actions: int | None = None
) -> Agent:
    """Load an agent, checking its weights against their saved hash and its env against the caller's.

    Only tensors and plain containers are read (``torch.load(weights_only=True)``):
    an agent file cannot run code.
    """
    path = Path(path)
    rebuild = "delete it and run `python -m trl_unlearn stage=pretrain` to rebuild it"
    if not path.is_file():
        raise UserError(f"agent file {path} does not exist; check agent.path or {rebuild.split(' and ')[1]}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
        metadata = payload["metadata"]
        state_dict = payload["state_dict"]
        if not all(isinstance(tensor, torch.Tensor) for tensor in state_dict.values()):
            raise TypeError("a state_dict entry is not a tensor")
    except Exception as error:
        raise UserError(
            f"agent file {path} is corrupted or not an agent ({type(error).__name__}); {rebuild}"
        ) from None
    saved_hash = payload.get("content_hash")
    if saved_hash is None:
        # Agents saved before content hashes existed: usable, but nothing vouches for them.
        log.warning(
            "agent file %s carries no content hash (an older file): its weights are not checked", path
        )
    elif weights_hash(state_dict) != saved_hash:
        raise UserError(
            f"agent file {path} was modified: its weights do not match their saved hash; {rebuild}"
        )
    for name, tensor in state_dict.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise UserError(f"agent file {path} holds non-finite weights (NaN or inf in {name}); {rebuild}")
    if env_id is not None and metadata.get("env_id") != env_id:
        raise UserError(
            f"agent file {path} was trained on {metadata.get('env_id')}, not {env_id}; "
            "pass an agent for this env (agent.path) or drop agent.path to train one"
        )
    for name, expected in (("obs_dim", obs_dim), ("n_actions", n_actions)):
        if expected is not None and metadata.get(name) != expected:
            raise UserError(
                f"agent file {path} has {name}={metadata.get(name)} but the env has {expected}; "
                "it was made for another environment"
            )
    agent = make_agent(metadata["env_id"], metadata["obs_dim"], metadata["n_actions"], metadata["hidden"])
    try:
        agent.module.load_state_dict(state_dict)
    except (RuntimeError, KeyError) as error:
        raise UserError(
            f"agent file {path} does not match the network ({error.__class__.__name__}); {rebuild}"
        ) from None
    agent.metadata = metadata
    return agent
