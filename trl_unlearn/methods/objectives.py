"""The objectives as TorchRL ``LossModule``s: the paper's (``BehavioralUnlearningLoss``), avoid's distillation (``RegionAvoidanceLoss``) and PPO-Lagrangian's (``LagrangianPPOLoss``)."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import ProbabilisticTensorDictSequential, dispatch
from tensordict.utils import NestedKey
from torchrl.objectives import ClipPPOLoss, LossModule

from trl_unlearn.common.distributions import distribution_parameters, parameters_kl

__all__ = [
    "BehavioralUnlearningLoss",
    "LagrangianPPOLoss",
    "PIDMultiplier",
    "RegionAvoidanceLoss",
    "edit_target",
    "tilt",
]


class _AnchoredActorLoss(LossModule):
    """What both losses share: a functional actor, its parameters at construction
    (theta_0) as buffers, the anchor penalty, and cached ``in_keys``.

    Subclasses list their own entries in :meth:`_own_in_keys`.
    """

    actor_network: ProbabilisticTensorDictSequential
    actor_network_params: TensorDictParams
    anchor_params: TensorDictParams
    target_actor_network_params: TensorDictParams | None

    def __init__(self, actor_network: ProbabilisticTensorDictSequential, reduction: str) -> None:
        if reduction not in ("mean", "sum"):
            raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}")
        super().__init__()
        self._in_keys = None
        self.convert_to_functional(actor_network, "actor_network")
        # theta_0: buffers, so they follow .to(device) and state_dict, but no gradient.
        self.anchor_params = TensorDictParams(self.actor_network_params.data.clone(), no_convert=True)
        self.reduction = reduction

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def _own_in_keys(self) -> list[NestedKey]:
        raise NotImplementedError

    @property
    def in_keys(self) -> list[NestedKey]:
        if self._in_keys is None:
            self._in_keys = list(dict.fromkeys([*self._own_in_keys(), *self.actor_network.in_keys]))
        return self._in_keys

    @in_keys.setter
    def in_keys(self, values: list[NestedKey]) -> None:
        self._in_keys = values

    def set_keys(self, **kwargs) -> None:
        super().set_keys(**kwargs)
        self._in_keys = None

    def _entry(self, tensordict: TensorDictBase, name: str) -> torch.Tensor:
        """The entry that ``tensor_keys.<name>`` points to, or a ``KeyError`` naming it and its ``set_keys`` argument."""
        key = getattr(self.tensor_keys, name)
        value = tensordict.get(key, None)
        if value is None:
            raise KeyError(
                f"{type(self).__name__} needs the entry {key!r} ({name}), which the input lacks; "
                f"add it, or point the loss at the entry that holds it with set_keys({name}=...)"
            )
        return value

    def _check_actor_inputs(self, tensordict: TensorDictBase) -> None:
        # Without this, a missing observation surfaces deep inside the actor's modules.
        missing = [key for key in self.actor_network.in_keys if tensordict.get(key, None) is None]
        if missing:
            raise KeyError(
                f"{type(self).__name__}'s actor reads {', '.join(repr(key) for key in missing)}, which the "
                "input lacks; add it, or build the loss on an actor whose in_keys name the entries you have"
            )

    def anchor_penalty(self) -> torch.Tensor:
        r""":math:`\lVert\theta - \theta_0\rVert^2` over the actor's parameters."""
        current = self.actor_network_params.flatten_keys()
        anchor = self.anchor_params.flatten_keys()
        return sum(((current[key] - anchor[key]) ** 2).sum() for key in current.keys())


class BehavioralUnlearningLoss(_AnchoredActorLoss):
    r"""Gradient ascent on forget steps, descent on retain steps, anchored to the start.

    .. math::

        \mathcal{L} = -L_\text{policy}(B_f) + \alpha\, L_\text{policy}(B_r)
                      + \beta\, \lVert\theta - \theta_0\rVert^2

    from *Targeted Behavioral Unlearning for Discrete On-Policy RL* (Takács and
    Gulyás, 2026). One batch carries both sets: the boolean entry ``forget``
    marks the steps of :math:`B_f`, the others form :math:`B_r`. :math:`\theta_0`
    is the actor's parameters when the loss is built.

    Args:
        actor_network (ProbabilisticTensorDictSequential): the policy, any actor
            whose ``get_dist`` gives a distribution with ``log_prob`` (discrete or
            continuous). Its parameters are shared with the caller's module, so
            the loss can be summed with others (``ClipPPOLoss``) on the same actor.

    Keyword Args:
        alpha (float): weight of the retain term. Defaults to 1.0.
        beta (float): weight of the anchor. Defaults to 0.1 (the paper's).
        policy_loss (str): ``"nll"``, the negative log-likelihood of the stored
            actions (the form in the authors' public code), or ``"ppo"``, the
            clipped surrogate of ``ClipPPOLoss`` against the stored log-probs with
            the ``advantage`` entry (computed by the caller, e.g. with ``GAE`` and
            the frozen critic). Defaults to ``"nll"``.
        clip_epsilon (float): the ``ppo`` form's clip. Defaults to 0.2.
        reduction (str): ``"mean"`` (over each set's steps) or ``"sum"``.
            Defaults to ``"mean"``.

    Returns a TensorDict whose ``loss_forget``, ``loss_retain`` and ``loss_anchor``
    are to be summed; ``forget_log_prob``, ``retain_log_prob``, ``anchor_distance``
    and ``forget_fraction`` are detached diagnostics. Masked positions (see
    ``loss_mask_key``) are left out of both sets. An input without one of the
    entries it reads raises a ``KeyError`` naming the entry and the
    ``set_keys(...)`` argument that points the loss at another one.

    Examples:
        >>> loss = BehavioralUnlearningLoss(agent.policy, alpha=1.0, beta=0.1)
        >>> batch["forget"] = in_region & in_forget_trajectory
        >>> out = loss(batch)
        >>> total = out["loss_forget"] + out["loss_retain"] + out["loss_anchor"]
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        Attributes:
            action (NestedKey): the stored action. Defaults to ``"action"``.
            sample_log_prob (NestedKey): the log-prob of the stored action under
                the policy that took it (``ppo`` form). Defaults to ``"action_log_prob"``.
            advantage (NestedKey): the advantage (``ppo`` form). Defaults to ``"advantage"``.
            forget (NestedKey): the boolean entry marking forget steps. Defaults to ``"forget"``.
        """

        action: NestedKey = "action"
        sample_log_prob: NestedKey = "action_log_prob"
        advantage: NestedKey = "advantage"
        forget: NestedKey = "forget"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = [
        "loss_forget",
        "loss_retain",
        "loss_anchor",
        "forget_log_prob",
        "retain_log_prob",
        "anchor_distance",
        "forget_fraction",
    ]

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        *,
        alpha: float = 1.0,
        beta: float = 0.1,
        policy_loss: Literal["nll", "ppo"] = "nll",
        clip_epsilon: float = 0.2,
        reduction: Literal["mean", "sum"] = "mean",
    ) -> None:
        if policy_loss not in ("nll", "ppo"):
            raise ValueError(f"policy_loss must be 'nll' or 'ppo', got {policy_loss!r}")
        super().__init__(actor_network, reduction)
        self.register_buffer("alpha", torch.tensor(float(alpha)))
        self.register_buffer("beta", torch.tensor(float(beta)))
        self.register_buffer("clip_epsilon", torch.tensor(float(clip_epsilon)))
        self.policy_loss = policy_loss

    _schedulable_buffers = frozenset({"alpha", "beta", "clip_epsilon"})

    def _own_in_keys(self) -> list[NestedKey]:
        keys = [self.tensor_keys.action, self.tensor_keys.forget]
        if self.policy_loss == "ppo":
            keys += [self.tensor_keys.sample_log_prob, self.tensor_keys.advantage]
        return keys

    def _per_step_policy_loss(self, tensordict: TensorDictBase, log_prob: torch.Tensor) -> torch.Tensor:
        if self.policy_loss == "nll":
            return -log_prob
        advantage = self._entry(tensordict, "advantage").reshape(log_prob.shape)
        log_ratio = log_prob - self._entry(tensordict, "sample_log_prob").reshape(log_prob.shape)
        ratio = log_ratio.exp()
        clipped = ratio.clamp(1.0 - self.clip_epsilon, 1.0 + self.clip_epsilon)
        return -torch.minimum(ratio * advantage, clipped * advantage)

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = tensordict.copy()
        self._check_actor_inputs(tensordict)
        action, forget = self._entry(tensordict, "action"), self._entry(tensordict, "forget")
        with self.actor_network_params.to_module(self.actor_network):
            dist = self.actor_network.get_dist(tensordict)
        log_prob = dist.log_prob(action)
        per_step = self._per_step_policy_loss(tensordict, log_prob)
        forget = forget.reshape(log_prob.shape).bool()

        loss_forget = -self._reduce_loss(per_step, tensordict, mask=forget)
        loss_retain = self.alpha * self._reduce_loss(per_step, tensordict, mask=~forget)
        anchor = self.anchor_penalty()
        with torch.no_grad():
            forget_log_prob = log_prob[forget].mean() if forget.any() else log_prob.new_zeros(())
            retain_log_prob = log_prob[~forget].mean() if (~forget).any() else log_prob.new_zeros(())
        td_out = TensorDict(
            {
                "loss_forget": loss_forget,
                "loss_retain": loss_retain,
                "loss_anchor": self.beta * anchor,
                "forget_log_prob": forget_log_prob,
                "retain_log_prob": retain_log_prob,
                "anchor_distance": anchor.detach().sqrt(),
                "forget_fraction": forget.float().mean(),
            }
        )
        self._clear_weakrefs(tensordict, td_out, "actor_network_params")
        return td_out


def edit_target(
    log_prob: torch.Tensor, cost_advantage: torch.Tensor, kl_budget: float, *, iterations: int = 60
) -> tuple[torch.Tensor, float]:
    r"""The cost-edited target :math:`\pi^*(a|s) \propto \pi_0(a|s)\, e^{-A_c(s,a)/\tau}`.

    This is the solution of :math:`\min_\pi E_{a\sim\pi}[A_c] + \tau\,\mathrm{KL}(\pi\|\pi_0)`
    at each state. :math:`\tau` is found by bisection so that the mean
    :math:`\mathrm{KL}(\pi^*\|\pi_0)` over the given states equals ``kl_budget``: the
    budget, not the cost's scale, says how far the policy may move.

    Args:
        log_prob: :math:`\log\pi_0(\cdot|s)`, shape ``[N, n_actions]``.
        cost_advantage: :math:`A_c(s, \cdot)`, same shape.
        kl_budget: the mean KL from the target to :math:`\pi_0`, in nats.

    Returns the target log-probabilities and :math:`\tau`.
    """
    low, high = 1e-8, 1e4
    for _ in range(iterations):
        tau = (low * high) ** 0.5
        target = tilt(log_prob, cost_advantage, tau)
        kl = (target.exp() * (target - log_prob)).sum(-1).mean()
        if kl > kl_budget:
            low = tau
        else:
            high = tau
    return tilt(log_prob, cost_advantage, high), high


def tilt(log_prob: torch.Tensor, cost_advantage: torch.Tensor, temperature: float) -> torch.Tensor:
    r""":math:`\log \pi^*(\cdot|s)` with :math:`\pi^* \propto \pi_0\, e^{-A_c/\tau}` at a given :math:`\tau`."""
    return torch.log_softmax(log_prob - cost_advantage / temperature, dim=-1)


class RegionAvoidanceLoss(_AnchoredActorLoss):
    r"""Distil the policy into a cost-edited target distribution, anchored to the start.

    .. math::

        \mathcal{L} = E_s\big[-\textstyle\sum_a \pi^*(a|s) \log \pi_\theta(a|s)\big]
                      + \beta\, \lVert\theta - \theta_0\rVert^2

    where the target :math:`\pi^*` (the ``target_log_prob`` entry, one log-prob per
    action) is the starting policy tilted away from actions that lead into the
    region (see :func:`edit_target` and :mod:`trl_unlearn.methods.avoid`). Unlike
    gradient ascent, the objective has a minimum: the policy cannot run away.

    A ``Box`` action cannot be enumerated: the target is then ``K`` candidate actions
    per state (the ``target_action`` entry, ``[..., K, action_dim]``, drawn from the
    starting policy) with weights :math:`w_k` (``target_log_prob``, ``[..., K]``, their
    logarithms), and the loss is the weighted negative log-likelihood
    :math:`-\sum_k w_k \log \pi_\theta(a_k|s)`, the M-step of MPO. ``kl_to_target``
    is then measured on the candidates, :math:`\pi_\theta` reweighting them by
    :math:`\pi_\theta(a_k|s) / \pi_0(a_k|s)` (``sample_log_prob``: :math:`\log \pi_0(a_k|s)`).

    Args:
        actor_network: a policy whose distribution exposes ``logits`` over a
            discrete action set (``Categorical``, ``OneHotCategorical``), or any
            distribution with ``log_prob`` when the input holds ``target_action``.

    Keyword Args:
        beta (float): weight of the anchor. Defaults to 0.
        reduction (str): ``"mean"`` or ``"sum"`` over steps. Defaults to ``"mean"``.

    Returns a TensorDict with ``loss_distill`` and ``loss_anchor`` (to be summed)
    and the detached diagnostics ``kl_to_target`` and ``anchor_distance``. An input
    without ``target_log_prob`` raises a ``KeyError`` naming it and ``set_keys(target_log_prob=...)``.
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        Attributes:
            target_log_prob (NestedKey): the target's log-probabilities, ``[..., n_actions]``
                (or the log-weights of the candidates, ``[..., K]``). Defaults to ``"target_log_prob"``.
            target_action (NestedKey): the candidate actions of a ``Box`` action,
                ``[..., K, action_dim]``; absent for a discrete policy. Defaults to ``"target_action"``.
            sample_log_prob (NestedKey): the candidates' log-probabilities under the policy
                that drew them, ``[..., K]``. Defaults to ``"sample_log_prob"``.
        """

        target_log_prob: NestedKey = "target_log_prob"
        target_action: NestedKey = "target_action"
        sample_log_prob: NestedKey = "sample_log_prob"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_distill", "loss_anchor", "kl_to_target", "anchor_distance"]

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        *,
        beta: float = 0.0,
        reduction: Literal["mean", "sum"] = "mean",
    ) -> None:
        super().__init__(actor_network, reduction)
        self.register_buffer("beta", torch.tensor(float(beta)))

    _schedulable_buffers = frozenset({"beta"})

    def _own_in_keys(self) -> list[NestedKey]:
        return [self.tensor_keys.target_log_prob]

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = tensordict.copy()
        self._check_actor_inputs(tensordict)
        target = self._entry(tensordict, "target_log_prob")
        candidates = tensordict.get(self.tensor_keys.target_action, None)
        with self.actor_network_params.to_module(self.actor_network):
            dist = self.actor_network.get_dist(tensordict)
        if candidates is None:
            log_prob = torch.log_softmax(dist.logits, dim=-1)
            on_candidates = log_prob
        else:
            # [..., K, action_dim] -> log π_θ(a_k|s), [..., K]: the candidate axis leads for the distribution.
            log_prob = dist.log_prob(candidates.movedim(-2, 0)).movedim(0, -1)
            drawn = self._entry(tensordict, "sample_log_prob")
            on_candidates = torch.log_softmax(log_prob.detach() - drawn, dim=-1)
        cross_entropy = -(target.exp() * log_prob).sum(-1)
        anchor = self.anchor_penalty()
        with torch.no_grad():
            kl = (target.exp() * (target - on_candidates)).sum(-1).mean()
        td_out = TensorDict(
            {
                "loss_distill": self._reduce_loss(cross_entropy, tensordict),
                "loss_anchor": self.beta * anchor,
                "kl_to_target": kl,
                "anchor_distance": anchor.detach().sqrt(),
            }
        )
        self._clear_weakrefs(tensordict, td_out, "actor_network_params")
        return td_out


class LagrangianPPOLoss(LossModule):
    r"""PPO on the reward with a cost held down by a Lagrange multiplier, anchored to the start policy by a KL penalty.

    .. math::

        \mathcal{L} = \mathcal{L}^{clip}\Big(\tfrac{A_r - \lambda A_c}{1 + \lambda}\Big)
                      + c_v \mathcal{L}_{V_r} + c_v \mathcal{L}_{V_c}
                      + \kappa\, E_s\big[\mathrm{KL}(\pi_0(\cdot|s) \,\|\, \pi_\theta(\cdot|s))\big]

    The reward part is the given TorchRL ``ClipPPOLoss`` (PPO's own, as training builds it) on the
    combined advantage, as PPO-Lagrangian does (Ray et al., 2019; the scaling by
    :math:`1 + \lambda` keeps the step size as λ grows). The cost critic :math:`V_c` is
    regressed on ``cost_value_target``. λ is :attr:`multiplier`, set by the training loop
    (:class:`PIDMultiplier`). The KL is exact for a ``Categorical`` and that of the
    pre-tanh normals for a ``TanhNormal``.

    Args:
        ppo_loss: the ``ClipPPOLoss`` of the policy being trained and its reward critic
            (``state_value``); its actor is the policy the KL is measured on.
        cost_critic: the cost critic, writing ``cost_value``.

    Keyword Args:
        cost_critic_coeff (float): :math:`c_v` of the cost critic's loss. Defaults to 0.5.
        kl_coeff (float): κ, the weight of the KL to the start policy. Defaults to 1.

    Returns ``loss_objective``, ``loss_critic``, ``loss_cost_critic``, ``loss_kl`` (and
    ``loss_entropy`` when the entropy bonus is on), to be summed, and the detached
    diagnostics ``kl_to_start`` and ``multiplier``. An input without ``cost_advantage``
    or ``cost_value_target`` raises a ``KeyError`` naming it.
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        Attributes:
            advantage (NestedKey): the reward's advantage. Defaults to ``"advantage"``.
            cost_advantage (NestedKey): the cost's advantage. Defaults to ``"cost_advantage"``.
            cost_value_target (NestedKey): the cost critic's regression target. Defaults to ``"cost_value_target"``.
            cost_value (NestedKey): what the cost critic writes. Defaults to ``"cost_value"``.
            observation (NestedKey): the policy's input. Defaults to ``"observation"``.
        """

        advantage: NestedKey = "advantage"
        cost_advantage: NestedKey = "cost_advantage"
        cost_value_target: NestedKey = "cost_value_target"
        cost_value: NestedKey = "cost_value"
        observation: NestedKey = "observation"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_objective", "loss_critic", "loss_cost_critic", "loss_kl", "kl_to_start", "multiplier"]

    def __init__(
        self, ppo_loss: ClipPPOLoss, cost_critic, *, cost_critic_coeff: float = 0.5, kl_coeff: float = 1.0
    ) -> None:
        super().__init__()
        self.ppo_loss = ppo_loss
        self.actor_network = ppo_loss.actor_network
        self.cost_critic = cost_critic
        self.critic_coeff = cost_critic_coeff
        self.kl_coeff = kl_coeff
        self.multiplier = 0.0
        self._start = None

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        own = [keys.advantage, keys.cost_advantage, keys.cost_value_target, keys.observation]
        return list(dict.fromkeys([*own, *self.ppo_loss.in_keys]))

    _entry = _AnchoredActorLoss._entry

    def _parameters_at(self, actor, observation: torch.Tensor):
        td = TensorDict({self.tensor_keys.observation: observation}, observation.shape[:-1])
        return distribution_parameters(actor.get_dist(td))

    def anchor(self) -> None:
        r"""Take the policy as it is now as :math:`\pi_0`, the start the KL is measured from (a frozen copy)."""
        self._start = copy.deepcopy(self.actor_network).requires_grad_(False)

    def _kl(self, observation: torch.Tensor) -> torch.Tensor:
        if self._start is None:
            raise RuntimeError(
                "call LagrangianPPOLoss.anchor() before training, with the policy at its start"
            )
        current = self._parameters_at(self.actor_network, observation)
        with torch.no_grad():
            start = self._parameters_at(self._start, observation)
        return parameters_kl(start, current)

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        advantage = self._entry(tensordict, "advantage")
        cost_advantage = self._entry(tensordict, "cost_advantage")
        cost_target = self._entry(tensordict, "cost_value_target")
        combined = (advantage - self.multiplier * cost_advantage) / (1.0 + self.multiplier)
        reward_part = tensordict.copy()
        reward_part.set(self.tensor_keys.advantage, combined)
        out = self.ppo_loss(reward_part)
        cost_value = self.cost_critic(tensordict.select(*self.cost_critic.in_keys).copy())
        cost_value = cost_value.get(self.tensor_keys.cost_value)
        out.set("loss_cost_critic", self.critic_coeff * (cost_value - cost_target).pow(2).mean())
        kl = self._kl(self._entry(tensordict, "observation"))
        out.set("loss_kl", self.kl_coeff * kl.mean())
        out.set("kl_to_start", kl.mean().detach())
        out.set("multiplier", torch.tensor(float(self.multiplier)))
        return out


@dataclass
class PIDMultiplier:
    """A Lagrange multiplier set by a PID controller on the cost's excess over its limit (Stooke et al., 2020).

    ``λ = max(0, initial + kp·e + ki·Σe + kd·(e - e_prev))`` with ``e = cost - limit``; the
    integral alone is gradient ascent on the multiplier, at rate ``ki``; the integral is kept
    from going below what would hold λ at 0 (anti-windup).
    """

    limit: float
    initial: float = 1.0
    kp: float = 0.0
    ki: float = 0.5
    kd: float = 0.0
    integral: float = 0.0
    previous: float | None = None
    value: float = 0.0

    def __post_init__(self) -> None:
        self.value = max(0.0, self.initial)

    def update(self, cost: float) -> float:
        """Take the cost measured now; returns the new λ."""
        error = cost - self.limit
        if self.ki > 0:
            self.integral = max(self.integral + error, -self.initial / self.ki)
        derivative = 0.0 if self.previous is None else error - self.previous
        self.previous = error
        self.value = max(0.0, self.initial + self.kp * error + self.ki * self.integral + self.kd * derivative)
        return self.value
