"""The paper's actor-critic, its continuous-action counterpart, and saving and loading agents with what made them.

For a ``Discrete`` action the network is the paper's: a shared two-layer MLP (64
units, tanh) feeding a policy head (logits of a categorical) and a value head. In
TorchRL terms it is an ``ActorValueOperator``: the policy operator is a
``ProbabilisticActor`` writing ``action`` and ``action_log_prob``, the value operator
writes ``state_value``.

For a ``Box`` action it is what TorchRL's MuJoCo PPO recipe builds: separate policy and
value MLPs (64 units, tanh), a ``TanhNormal`` over the action's bounds with a
state-independent scale. Their shared operator scales the observation by running
statistics that pre-training updates and that are saved with the agent
(:class:`ObservationScaler`), as users of MuJoCo agents expect.
"""

from __future__ import annotations

import copy
import errno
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
from tensordict import TensorDict
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule, TensorDictModuleBase
from torch import nn
from torch.distributions import Categorical
from torchrl.modules import ActorValueOperator, ProbabilisticActor, TanhNormal, ValueOperator

from trl_unlearn._version import __version__
from trl_unlearn.common.distributions import distribution_parameters, parameters_kl
from trl_unlearn.common.errors import UserError
from trl_unlearn.common.threads import library_entry_point
from trl_unlearn.envs.vector import env_spec

__all__ = [
    "Agent",
    "LeadingInputs",
    "ObservationScaler",
    "as_agent",
    "load_agent",
    "make_agent",
    "make_continuous_agent",
    "new_agent",
    "policy_kl",
    "policy_parameters",
    "record_hash",
    "save_agent",
    "unsound",
    "weights_hash",
]

log = logging.getLogger("trl_unlearn")

# 2: the file's record_hash covers the metadata as well as the weights (issue 38).
AGENT_FORMAT = 2
# What an agent's metadata decides about how it acts, which its weights do not pin down.
_SPEC_KEYS = ("obs_dim", "n_actions", "action_low", "action_high", "policy_inputs")


def _layer(n_in: int, n_out: int, gain: float) -> nn.Linear:
    # Orthogonal initialisation with small policy-head gain: the usual PPO recipe
    # (CleanRL, SB3); the paper does not say, and this is what trains CartPole reliably.
    layer = nn.Linear(n_in, n_out)
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


@dataclass
class Agent:
    """An actor-critic and the metadata that says what made it.

    ``module`` is the package's :func:`make_agent` network, or a user's own TorchRL
    actor (see :meth:`from_actor`), used as it is: methods edit it in place.
    """

    module: ActorValueOperator | TensorDictModuleBase
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.module, TensorDictModuleBase):
            raise UserError(
                f"an Agent wraps a TorchRL actor (a TensorDictModule such as a ProbabilisticActor), not a "
                f"{type(self.module).__name__}; wrap your network in TensorDictModule(net, "
                "in_keys=['observation'], out_keys=['logits']) and a ProbabilisticActor"
            )

    @classmethod
    def from_actor(
        cls,
        actor: TensorDictModuleBase,
        *,
        obs_dim: int | None = None,
        n_actions: int | None = None,
        env_id: str | None = None,
        **metadata: Any,
    ) -> Agent:
        """A user's own discrete TorchRL actor as an agent the methods can edit (in place).

        ``actor`` reads ``observation`` and its distribution has ``logits`` (a
        ``ProbabilisticActor`` with a ``Categorical``). ``obs_dim`` defaults to the
        input size of its first ``nn.Linear``, ``n_actions`` to the width of its logits.
        Without a critic, the paper's ``ppo`` form is unavailable (``nll`` is not).
        """
        agent = cls(actor, {"env_id": env_id, **metadata})
        if obs_dim is None:
            first = next((m for m in actor.modules() if isinstance(m, nn.Linear)), None)
            if first is None:
                raise UserError(
                    "cannot tell the actor's observation size (it has no nn.Linear); pass obs_dim="
                )
            obs_dim = first.in_features
        if n_actions is None:
            n_actions = int(_logits(actor, torch.zeros(1, obs_dim)).shape[-1])
        agent.metadata.update(obs_dim=obs_dim, n_actions=n_actions)
        return agent

    @property
    def policy(self) -> ProbabilisticActor:
        """The actor: ``observation -> action, action_log_prob`` (and ``logits``)."""
        if isinstance(self.module, ActorValueOperator):
            return self.module.get_policy_operator()
        return self.module

    @property
    def value(self) -> TensorDictModule:
        """The critic: ``observation -> state_value``."""
        if not isinstance(self.module, ActorValueOperator):
            raise UserError(
                "this agent is a bare actor without a critic, which this needs (the paper's ppo form, "
                "fine-tuning); use policy_loss='nll', or an agent from make_agent / load_agent"
            )
        return self.module.get_value_operator()

    @property
    def obs_dim(self) -> int:
        return self._described("obs_dim")

    @property
    def n_actions(self) -> int:
        if self.continuous:
            raise UserError(
                f"this agent acts in a Box (continuous action of size {self.action_dim}); this needs a "
                "Discrete action (one of n_actions)"
            )
        return int(self._described("n_actions"))

    @property
    def continuous(self) -> bool:
        """Whether the agent's action is a ``Box`` vector (a ``TanhNormal`` actor)."""
        return self.metadata.get("action_low") is not None

    @property
    def action_dim(self) -> int:
        return len(self.metadata["action_low"]) if self.continuous else 1

    @property
    def observation_scaler(self) -> ObservationScaler | None:
        """The running observation statistics the networks read through, or None (the paper's network)."""
        return next((m for m in self.module.modules() if isinstance(m, ObservationScaler)), None)

    @property
    def env_id(self) -> str:
        return self._described("env_id")

    def _described(self, key: str) -> Any:
        if self.metadata.get(key) is None:
            raise UserError(
                f"this agent's metadata does not say its {key}; build it with Agent.from_actor(actor, ...), "
                "which infers the sizes, or pass them there"
            )
        return self.metadata[key]

    def content_hash(self) -> str:
        """The hash of the weights as they are now (:func:`weights_hash`): what the agent *is*."""
        return weights_hash(self.module.state_dict())

    def clone(self) -> Agent:
        if not isinstance(self.module, ActorValueOperator):
            return copy.deepcopy(self)
        clone = _build(self.metadata)
        clone.module.load_state_dict(self.module.state_dict())
        clone.metadata = json.loads(json.dumps(self.metadata))
        return clone


def as_agent(agent: Agent | TensorDictModuleBase) -> Agent:
    """``agent`` itself, or a TorchRL actor as :meth:`Agent.from_actor` wraps it (the same module, edited in place)."""
    return agent if isinstance(agent, Agent) else Agent.from_actor(agent)


def _logits(actor: TensorDictModuleBase, observation: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        try:
            dist = actor.get_dist(TensorDict({"observation": observation}, [observation.shape[0]]))
        except (KeyError, RuntimeError, AttributeError) as error:
            raise UserError(
                f"the actor does not map an observation of size {observation.shape[-1]} to a distribution "
                f"({type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}); it needs "
                "in_keys=['observation'] and a get_dist (a ProbabilisticActor); pass obs_dim= if the size is wrong"
            ) from None
    if not hasattr(dist, "logits"):
        raise UserError(
            f"the actor's distribution ({type(dist).__name__}) has no logits: an actor of your own must be "
            "discrete (a ProbabilisticActor with a Categorical); a Box-action agent is one that "
            "make_continuous_agent builds (or stage=pretrain trains)"
        )
    return dist.logits


class ObservationScaler(nn.Module):
    """``(x - mean) / sqrt(var + eps)``, clipped to ``±clip``, from running statistics kept as buffers.

    The statistics change only through :meth:`update` (pre-training calls it after each
    batch's update, so a batch's log-probabilities and values are those its update saw); any
    other use reads them frozen. Before any update it is the identity. The clip of 10 is
    Stable-Baselines3's ``VecNormalize`` default.
    """

    def __init__(self, obs_dim: int, *, clip: float = 10.0, eps: float = 1e-8):
        super().__init__()
        self.register_buffer("mean", torch.zeros(obs_dim))
        self.register_buffer("var", torch.ones(obs_dim))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.clip, self.eps = clip, eps

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        # MuJoCo's observations are float64; the networks are float32.
        observation = observation.to(self.mean.dtype)
        return ((observation - self.mean) / torch.sqrt(self.var + self.eps)).clamp(-self.clip, self.clip)

    @torch.no_grad()
    def update(self, observation: torch.Tensor) -> None:
        """Merge a batch ``[N, obs_dim]`` into the statistics (Chan et al.'s parallel mean and variance)."""
        batch = observation.reshape(-1, self.mean.shape[0]).double()  # float64 sums over a long training
        n, total = batch.shape[0], float(self.count)
        if n == 0:
            return
        batch_mean, batch_var = batch.mean(0), batch.var(0, unbiased=False)
        mean, var = self.mean.double(), self.var.double()
        if total == 0:
            new_mean, new_var = batch_mean, batch_var
        else:
            delta = batch_mean - mean
            combined = total + n
            new_mean = mean + delta * n / combined
            new_var = (var * total + batch_var * n + delta**2 * total * n / combined) / combined
        self.mean.copy_(new_mean.float())
        self.var.copy_(new_var.float())
        self.count.fill_(total + n)


def new_agent(spec: Any, hidden: int = 64) -> Agent:
    """A freshly initialised agent for the env that ``spec`` (an :class:`~trl_unlearn.envs.vector.EnvSpec`) describes."""
    if spec.continuous:
        return make_continuous_agent(spec.env_id, spec.obs_dim, spec.action_low, spec.action_high, hidden)
    return make_agent(spec.env_id, spec.obs_dim, spec.n_actions, hidden, policy_inputs=spec.policy_inputs)


def _build(metadata: dict) -> Agent:
    """An agent of the shape ``metadata`` describes (weights freshly initialised)."""
    if metadata.get("action_low") is not None:
        return make_continuous_agent(
            metadata["env_id"],
            metadata["obs_dim"],
            metadata["action_low"],
            metadata["action_high"],
            metadata["hidden"],
        )
    return make_agent(
        metadata["env_id"],
        metadata["obs_dim"],
        metadata["n_actions"],
        metadata["hidden"],
        policy_inputs=metadata.get("policy_inputs"),
    )


class StoredActionTanhNormal(TanhNormal):
    """A ``TanhNormal`` whose sample's log-probability is the one a loss later gives the stored action.

    ``TanhNormal.rsample_and_log_prob`` (what a ``ProbabilisticActor`` calls) scores the exact
    pre-tanh draw; ``ClipPPOLoss`` and the methods' ratios rescore the stored float32 action,
    inverting its tanh. Near saturation the two disagree: by up to 3.8 nats, 1.7 on average, on a
    Pendulum batch at a pre-tanh ``loc`` of 8 (``tests/test_continuous.py``), so a PPO ratio that
    must start at 1 did not. Here the sample is scored as it is stored; the draws are the same.
    """

    def rsample_and_log_prob(self, sample_shape: torch.Size | tuple[int, ...] = ()):
        sample = self.rsample(sample_shape)
        return sample, self.log_prob(sample)

    def sample_and_log_prob(self, sample_shape: torch.Size | tuple[int, ...] = ()):
        sample = self.sample(sample_shape)
        return sample, self.log_prob(sample)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        return super().log_prob(value.clone())  # a copy: never the transform's remembered draw


def make_continuous_agent(env_id: str, obs_dim: int, low: Any, high: Any, hidden: int = 64) -> Agent:
    """A freshly initialised agent for an env with ``obs_dim`` inputs and a ``Box`` action in ``[low, high]``.

    TorchRL's MuJoCo PPO recipe: policy and value MLPs of their own, a ``TanhNormal``
    whose pre-tanh scale is one learnt parameter per action dimension (1 at the start),
    both reading the observation through an :class:`ObservationScaler`.
    """
    low_t, high_t = torch.as_tensor(low, dtype=torch.float32), torch.as_tensor(high, dtype=torch.float32)
    action_dim = low_t.numel()
    scaler = TensorDictModule(
        ObservationScaler(obs_dim), in_keys=["observation"], out_keys=["scaled_observation"]
    )
    policy_net = nn.Sequential(
        _layer(obs_dim, hidden, math.sqrt(2)),
        nn.Tanh(),
        _layer(hidden, hidden, math.sqrt(2)),
        nn.Tanh(),
        _layer(hidden, action_dim, 0.01),
        AddStateIndependentNormalScale(action_dim, scale_mapping="exp", scale_lb=1e-4),
    )
    policy = ProbabilisticActor(
        TensorDictModule(policy_net, in_keys=["scaled_observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=StoredActionTanhNormal,
        distribution_kwargs={"low": low_t, "high": high_t, "tanh_loc": False},
        return_log_prob=True,
    )
    value_net = nn.Sequential(
        _layer(obs_dim, hidden, math.sqrt(2)),
        nn.Tanh(),
        _layer(hidden, hidden, math.sqrt(2)),
        nn.Tanh(),
        _layer(hidden, 1, 1.0),
    )
    value = ValueOperator(value_net, in_keys=["scaled_observation"])
    module = ActorValueOperator(scaler, policy, value)
    metadata = {
        "env_id": env_id,
        "obs_dim": obs_dim,
        "n_actions": None,
        "action_low": [float(v) for v in low_t],
        "action_high": [float(v) for v in high_t],
        "hidden": hidden,
    }
    return Agent(module, metadata)


@torch.no_grad()
def policy_kl(agent: Agent, observation: torch.Tensor, start: Any) -> torch.Tensor:
    """Per-state ``KL(π_start ‖ π)`` at ``observation``, ``start`` being :func:`policy_parameters` of the start."""
    return parameters_kl(start, policy_parameters(agent, observation))


@torch.no_grad()
def policy_parameters(agent: Agent, observation: torch.Tensor, chunk: int = 65_536) -> Any:
    """What fixes the policy at each state (:func:`~trl_unlearn.common.distributions.distribution_parameters`):
    log-probabilities ``[N, n_actions]``, or ``(loc, scale)`` of a ``TanhNormal``; ``chunk`` states at a
    time, so that a store of millions of steps needs no more memory than this many."""
    parts = [
        distribution_parameters(agent.policy.get_dist(TensorDict({"observation": part}, [part.shape[0]])))
        for part in observation.split(chunk)
    ]
    if len(parts) == 1:
        return parts[0]
    if isinstance(parts[0], torch.Tensor):
        return torch.cat(parts)
    return tuple(torch.cat(values) for values in zip(*parts, strict=True))


class LeadingInputs(nn.Module):
    """The first ``count`` entries of the observation: the part an agent learns from.

    A gridworld's observation carries, after what the agent sees, the features behaviours
    are written over (its position, what it carries: :mod:`trl_unlearn.envs.gridworlds`); the
    agent must not read them, and the stored data and behaviours must.
    """

    def __init__(self, count: int):
        super().__init__()
        self.count = count

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return observation[..., : self.count]

    def extra_repr(self) -> str:
        return f"count={self.count}"


def make_agent(
    env_id: str, obs_dim: int, n_actions: int, hidden: int = 64, *, policy_inputs: int | None = None
) -> Agent:
    """A freshly initialised agent for an env with ``obs_dim`` inputs and ``n_actions`` actions.

    With ``policy_inputs``, the networks read only the observation's first ``policy_inputs``
    entries (:class:`LeadingInputs`).
    """
    reads = obs_dim if policy_inputs is None else policy_inputs
    if not 0 < reads <= obs_dim:
        raise ValueError(f"policy_inputs={policy_inputs} is not in [1, obs_dim={obs_dim}]")
    layers = [_layer(reads, hidden, math.sqrt(2)), nn.Tanh(), _layer(hidden, hidden, math.sqrt(2)), nn.Tanh()]
    if policy_inputs is not None:
        layers.insert(0, LeadingInputs(policy_inputs))
    trunk = TensorDictModule(nn.Sequential(*layers), in_keys=["observation"], out_keys=["hidden"])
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
    if policy_inputs is not None:
        metadata["policy_inputs"] = policy_inputs
    return Agent(module, metadata)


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


def record_hash(state_dict: dict[str, torch.Tensor], metadata: dict) -> str:
    """sha256 of the metadata (action bounds, sizes, what made the agent) together with :func:`weights_hash`.

    An agent acts through its metadata too (a ``Box`` action's bounds are read from it), so
    an agent file's hash must cover both: one changed bound or size changes it.
    """
    text = json.dumps(metadata, sort_keys=True, default=repr)
    return hashlib.sha256(f"{weights_hash(state_dict)}|{text}".encode()).hexdigest()


def _unvouched_metadata(metadata: dict, path: Path, rebuild: str) -> None:
    """Check the metadata of a format-1 file, whose hash covers its weights only, against its env.

    Such files (the shipped agents among them) are accepted only where what the metadata
    says about acting is exactly what the env says; their weights are checked by their hash.
    """
    env_id = metadata.get("env_id")
    try:
        spec = env_spec(env_id)
    except Exception:
        if metadata.get("action_low") is None:
            log.warning(
                "agent file %s is an older file whose hash does not cover its metadata, and its env %r "
                "cannot be made to check it: its sizes are checked by its weights' shapes only",
                path,
                env_id,
            )
            return
        raise UserError(
            f"agent file {path} is an older file whose hash does not cover its action bounds, and its env "
            f"{env_id!r} cannot be made to check them; load it with that env registered, or {rebuild}"
        ) from None
    expected = {
        "obs_dim": spec.obs_dim,
        "n_actions": spec.n_actions,
        "action_low": None if spec.action_low is None else [float(v) for v in spec.action_low],
        "action_high": None if spec.action_high is None else [float(v) for v in spec.action_high],
        "policy_inputs": spec.policy_inputs,
    }
    for key in _SPEC_KEYS:
        if metadata.get(key) != expected[key]:
            raise UserError(
                f"agent file {path} was modified: its {key} is {metadata.get(key)!r} but {env_id} has "
                f"{expected[key]!r}, and an older file's hash does not cover its metadata; {rebuild}"
            )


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
    except OSError as error:
        Path(tmp_name).unlink(missing_ok=True)
        if error.filename is None:  # a failed write names no file: this is the one that failed
            raise OSError(error.errno, error.strerror, str(path)) from error
        raise
    except RuntimeError as error:  # torch's zip writer over a failed write (a full disk)
        Path(tmp_name).unlink(missing_ok=True)
        raise RuntimeError(f"{error} (writing {path})") from error
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise


def save_agent(agent: Agent, path: str | Path) -> Path:
    """Write the agent's weights and metadata to ``path`` atomically, with their hashes.

    ``content_hash`` is the weights' (:meth:`Agent.content_hash`, which keys stores and
    results); ``record_hash`` covers the metadata as well (:func:`record_hash`).
    """
    if not isinstance(agent, Agent):
        raise UserError(f"save_agent() takes an Agent, got {type(agent).__name__}")
    path = Path(path)
    if path.is_dir():
        raise UserError(
            f"{path} is a folder; save_agent writes a file: give a file's path, e.g. {path / 'agent.pt'}"
        )
    # The write renames a new file over path: a device, FIFO or socket there would be replaced by it.
    if not path.is_symlink() and path.exists() and not path.is_file():
        raise UserError(
            f"{path} is not a regular file (a device, FIFO or socket), and save_agent would replace it with one; "
            "give the path of a new or regular file, such as agent.pt"
        )
    state_dict = agent.module.state_dict()
    payload = {
        "format": AGENT_FORMAT,
        "library_version": __version__,
        "metadata": agent.metadata,
        "state_dict": state_dict,
        "content_hash": weights_hash(state_dict),
        "record_hash": record_hash(state_dict, agent.metadata),
    }
    try:
        atomic_save(payload, path)
    except OSError as error:
        if error.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
            raise  # the disk is full: the CLI says so, and clears the run's outputs
        raise UserError(
            f"the agent cannot be written to {path} ({error.strerror or error}); give a path in a writable folder"
        ) from None
    return path


def check_agent_fits(agent: Agent, env_id: str, obs_dim: int) -> None:
    """One line where ``agent`` reads observations of another size than ``env_id``'s (an agent of another env)."""
    size = agent.metadata.get("obs_dim")
    if isinstance(size, int) and size != obs_dim:
        raise UserError(
            f"the agent reads {size}-dimensional observations and {env_id}'s are {obs_dim}-dimensional: it was "
            f"trained on another env ({agent.metadata.get('env_id', 'unknown')}); use an agent of {env_id}"
        )


@library_entry_point
def load_agent(
    path: str | Path,
    *,
    env_id: str | None = None,
    obs_dim: int | None = None,
    n_actions: int | None = None,
    policy_inputs: int | None = None,
) -> Agent:
    """Load an agent, checking its weights against their saved hash and its env against the caller's.

    Only tensors and plain containers are read (``torch.load(weights_only=True)``):
    an agent file cannot run code.
    """
    if not isinstance(path, str | os.PathLike):
        raise UserError(f"load_agent() takes the agent file's path, got {type(path).__name__}")
    path = Path(path)
    rebuild = (
        "point agent.path at an agent saved by trl_unlearn, or, for a cached agent, delete the file and "
        "rerun (it is trained again)"
    )
    if not path.is_file():
        raise UserError(
            f"agent file {path} does not exist; check agent.path, or drop it to use the env's agent"
        )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
        metadata = payload["metadata"]
        state_dict = payload["state_dict"]
        if not isinstance(metadata, dict):
            raise TypeError("the metadata is not a dict")
        if not all(isinstance(tensor, torch.Tensor) for tensor in state_dict.values()):
            raise TypeError("a state_dict entry is not a tensor")
        # Metadata nested past Python's recursion limit cannot be hashed or copied (RecursionError).
        json.dumps(metadata, sort_keys=True, default=repr)
    except Exception:
        raise UserError(
            f"agent file {path} is not an agent file saved by trl_unlearn, or is damaged; {rebuild}"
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
    saved_record = payload.get("record_hash")
    if saved_record is not None or payload.get("format", 1) >= 2:
        if saved_record != record_hash(state_dict, metadata):
            raise UserError(
                f"agent file {path} was modified: its metadata (action bounds, sizes, what made it) does "
                f"not match its saved hash; {rebuild}"
            )
    else:
        _unvouched_metadata(metadata, path, rebuild)
    for name, tensor in state_dict.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise UserError(f"agent file {path} holds non-finite weights (NaN or inf in {name}); {rebuild}")
    if env_id is not None and metadata.get("env_id") != env_id:
        raise UserError(
            f"agent file {path} was trained on {metadata.get('env_id')}, not {env_id}; "
            "pass an agent for this env (agent.path) or drop agent.path to train one"
        )
    if env_id is not None and metadata.get("action_low") is not None:
        _bounds_are_the_envs(metadata, env_id, path, rebuild)
    for name, expected in (("obs_dim", obs_dim), ("n_actions", n_actions)):
        if expected is not None and metadata.get(name) != expected:
            raise UserError(
                f"agent file {path} has {name}={metadata.get(name)} but the env has {expected}; "
                "it was made for another environment"
            )
    if policy_inputs is not None and metadata.get("policy_inputs") != policy_inputs:
        raise UserError(
            f"agent file {path} reads {metadata.get('policy_inputs') or 'all'} observation entries, but an agent "
            f"of {env_id or 'this env'} reads its first {policy_inputs} (the view; the features after it are "
            f"for behaviours, never the agent's input); {rebuild}"
        )
    _sizes_fit(metadata, state_dict, path, rebuild)
    try:
        agent = _build(metadata)
        agent.module.load_state_dict(state_dict)
    except (RuntimeError, KeyError, TypeError, ValueError) as error:
        raise UserError(
            f"agent file {path} does not match the network ({error.__class__.__name__}); {rebuild}"
        ) from None
    agent.metadata = metadata
    problem = unsound(agent)
    if problem is not None:
        raise UserError(f"agent file {path} is not a usable agent ({problem}); {rebuild}")
    return agent


def _sizes_fit(metadata: dict, state_dict: dict, path: Path, rebuild: str) -> None:
    """Refuse sizes no network of these weights has, before one of those sizes is built: a rehashed
    ``hidden: 6000`` took half a minute and a gigabyte to initialise, and its shape check came after."""
    held = sum(tensor.numel() for tensor in state_dict.values())
    for key in ("obs_dim", "n_actions", "hidden", "policy_inputs"):
        value = metadata.get(key)
        if value is None and key in ("n_actions", "policy_inputs"):
            continue
        # The hidden layer alone holds hidden² weights, an input or output layer at least one per size.
        least = value * value if key == "hidden" and isinstance(value, int) else value
        if isinstance(value, bool) or not isinstance(value, int) or value < 1 or least > held:
            raise UserError(
                f"agent file {path} says {key}={value!r}, which does not fit its {held} weights; {rebuild}"
            )


def _bounds_are_the_envs(metadata: dict, env_id: str, path: Path, rebuild: str) -> None:
    """The action bounds an agent scales its actions to must be its env's (a hash vouches for a file, not
    for what was written into it before hashing)."""
    try:
        spec = env_spec(env_id)
    except Exception:
        return  # an env that cannot be made here is refused where it is made, in one line
    for key, bound in (("action_low", spec.action_low), ("action_high", spec.action_high)):
        if bound is not None and metadata.get(key) != [float(v) for v in bound]:
            raise UserError(
                f"agent file {path} scales its actions to {key}={metadata.get(key)}, but {env_id} has "
                f"{[float(v) for v in bound]}; {rebuild}"
            )


# No weight of a trained agent comes near this; 3e38 in a layer passes a finiteness check and overflows in use.
WEIGHT_BOUND = 1e6


def _probe_observations(obs_dim: int) -> torch.Tensor:
    """±1, and seeded normal draws at scales 1 to 1000: weights that cancel on one probe do not on all of
    them. Drawn from a generator of its own, so that probing never moves the global RNG (a resumed run's)."""
    generator = torch.Generator().manual_seed(0)
    draws = [torch.randn(8, obs_dim, generator=generator) * scale for scale in (1.0, 10.0, 100.0, 1000.0)]
    return torch.cat([torch.ones(1, obs_dim), -torch.ones(1, obs_dim), *draws])


@torch.no_grad()
def unsound(agent: Agent) -> str | None:
    """What makes ``agent`` unusable, or None: a weight or buffer that is NaN or inf, a weight past
    :data:`WEIGHT_BOUND`, or a policy or critic whose outputs overflow on the probe observations."""
    for name, tensor in agent.module.state_dict().items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            return f"{name} holds NaN or inf"
    for name, parameter in agent.module.named_parameters():
        if parameter.numel() and float(parameter.abs().max()) > WEIGHT_BOUND:
            return f"{name} holds a weight of {float(parameter.abs().max()):.3g}, past {WEIGHT_BOUND:.0e}"
    probe = _probe_observations(agent.obs_dim)
    parameters = policy_parameters(agent, probe)
    values = parameters if isinstance(parameters, torch.Tensor) else torch.cat(parameters)
    if not bool(torch.isfinite(values).all()):
        return "its policy's outputs overflow (NaN or inf)"
    if isinstance(agent.module, ActorValueOperator):
        state_value = agent.value(TensorDict({"observation": probe}, [probe.shape[0]]))["state_value"]
        if not bool(torch.isfinite(state_value).all()):
            return "its critic's values overflow (NaN or inf)"
    return None
