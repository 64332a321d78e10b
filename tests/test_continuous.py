"""Agents with a Box action: the TanhNormal actor, its observation scaling, and every method on it."""

import json
import math
import warnings

import gymnasium as gym
import pytest
import torch
from tensordict import TensorDict

from tests.conftest import run_cli
from trl_unlearn.agents.agent import (
    ObservationScaler,
    load_agent,
    make_continuous_agent,
    new_agent,
    policy_kl,
    policy_parameters,
    save_agent,
)
from trl_unlearn.common.errors import UserError
from trl_unlearn.envs.vector import env_spec, make_env
from trl_unlearn.methods.avoid import AvoidanceConfig, AvoidanceWarning, avoid
from trl_unlearn.methods.critics import CriticEnsemble
from trl_unlearn.methods.objectives import RegionAvoidanceLoss, edit_target

PENDULUM = "Pendulum-v1"


def test_a_bounded_box_action_is_described_by_its_bounds():
    spec = env_spec(PENDULUM)
    assert spec.continuous and spec.n_actions is None
    assert (spec.action_low, spec.action_high, spec.action_dim) == ((-2.0,), (2.0,), 1)
    assert not env_spec("CartPole-v1").continuous


def test_an_unbounded_box_action_is_refused_in_one_line(monkeypatch):
    real_make = gym.make

    def unbounded(env_id, **kwargs):
        env = real_make(PENDULUM)
        env.action_space = gym.spaces.Box(-float("inf"), float("inf"), (1,))
        return env

    monkeypatch.setattr(gym, "make", unbounded)
    env_spec.cache_clear()
    try:
        with pytest.raises(UserError, match="finite bounds"):
            env_spec("Unbounded-v0")
    finally:
        env_spec.cache_clear()


def test_a_mujoco_env_without_mujoco_names_the_extra(monkeypatch):
    def missing(env_id, **kwargs):
        raise gym.error.DependencyNotInstalled(
            'MuJoCo is not installed, run `pip install "gymnasium[mujoco]"`'
        )

    monkeypatch.setattr(gym, "make", missing)
    env_spec.cache_clear()
    try:
        with pytest.raises(UserError, match=r"trl_unlearn\[mujoco\]"):
            env_spec("Walker2d-v5")
    finally:
        env_spec.cache_clear()


def test_the_actor_log_probability_is_the_tanh_normal_density_by_hand():
    torch.manual_seed(0)
    agent = make_continuous_agent(PENDULUM, 3, [-2.0], [2.0])
    observation = torch.randn(5, 3)
    loc, scale = policy_parameters(agent, observation)
    action = torch.tensor([[-1.9], [-0.5], [0.0], [0.7], [1.99]])
    dist = agent.policy.get_dist(TensorDict({"observation": observation}, [5]))
    # a = 2 tanh(u): u = atanh(a / 2), density N(u; loc, scale) / |da/du|, da/du = 2 (1 - tanh(u)^2).
    u = torch.atanh(action / 2.0)
    by_hand = (
        -0.5 * ((u - loc) / scale) ** 2
        - torch.log(scale)
        - 0.5 * math.log(2 * math.pi)
        - torch.log(2.0 * (1 - torch.tanh(u) ** 2))
    ).sum(-1)
    torch.testing.assert_close(dist.log_prob(action), by_hand, atol=1e-4, rtol=1e-4)


def test_the_scaler_merges_batches_into_the_statistics_of_all_of_them():
    data = torch.randn(1000, 3) * torch.tensor([1.0, 10.0, 0.1]) + torch.tensor([5.0, -2.0, 0.0])
    scaler = ObservationScaler(3)
    torch.testing.assert_close(scaler(data[:4]), data[:4].clamp(-10, 10))  # identity before any update
    for chunk in data.split(137):
        scaler.update(chunk)
    torch.testing.assert_close(scaler.mean, data.mean(0), atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(scaler.var, data.var(0, unbiased=False), atol=1e-3, rtol=1e-4)
    assert float(scaler.count) == 1000


def test_a_saved_continuous_agent_comes_back_acting_the_same(tmp_path):
    torch.manual_seed(1)
    agent = new_agent(env_spec(PENDULUM))
    agent.observation_scaler.update(torch.randn(64, 3) * 3)
    path = save_agent(agent, tmp_path / "agent.pt")
    loaded = load_agent(path, env_id=PENDULUM, obs_dim=3, n_actions=None)
    observation = torch.randn(8, 3)
    original, restored = policy_parameters(agent, observation), policy_parameters(loaded, observation)
    for before, after in zip(original, restored, strict=True):
        torch.testing.assert_close(before, after)
    torch.testing.assert_close(loaded.observation_scaler.mean, agent.observation_scaler.mean)
    assert loaded.content_hash() == agent.content_hash()
    assert loaded.clone().content_hash() == agent.content_hash()


def test_the_kl_of_tanh_normals_is_the_kl_of_their_normals():
    torch.manual_seed(2)
    agent = make_continuous_agent(PENDULUM, 3, [-2.0], [2.0])
    observation = torch.randn(16, 3)
    start = policy_parameters(agent, observation)
    assert float(policy_kl(agent, observation, start).abs().max()) == 0.0
    scale = next(p for name, p in agent.module.named_parameters() if "state_independent_scale" in name)
    with torch.no_grad():
        scale.add_(math.log(2.0))  # σ doubles
    # KL(N(μ, σ) ‖ N(μ, 2σ)) = log 2 + 1/8 - 1/2.
    expected = math.log(2.0) + 1 / 8 - 0.5
    torch.testing.assert_close(
        policy_kl(agent, observation, start), torch.full((16,), expected), atol=1e-5, rtol=1e-5
    )


@pytest.mark.parametrize(("start", "current"), [((0.3, 0.5), (-0.4, 0.8)), ((1.5, 0.3), (0.2, 1.2))])
def test_the_kl_of_two_tanh_normals_is_their_actions_kl_by_numerical_integration(start, current):
    from torchrl.modules import TanhNormal

    from trl_unlearn.common.distributions import parameters_kl

    low, high = torch.tensor([-2.0]), torch.tensor([2.0])
    p, q = (
        TanhNormal(torch.tensor([[loc]]), torch.tensor([[scale]]), low=low, high=high)
        for loc, scale in (start, current)
    )
    # KL(p ‖ q) = ∫ p(a) log p(a)/q(a) da over the squashed action a in (-2, 2), on a fine grid in
    # the pre-tanh variable u (a = 2 tanh u), where the density p(a) da = N(u) du has no edge to resolve.
    u = torch.linspace(-12.0, 12.0, 400_001, dtype=torch.float64)
    action = (2.0 * torch.tanh(u)).clamp(-2.0 + 1e-6, 2.0 - 1e-6).float().reshape(-1, 1, 1)
    log_p, log_q = p.log_prob(action).double().squeeze(), q.log_prob(action).double().squeeze()
    density_u = torch.distributions.Normal(*map(float, start)).log_prob(u).exp()
    numerical = torch.trapezoid(density_u * (log_p - log_q), u)
    closed_form = parameters_kl(
        (torch.tensor([[start[0]]]), torch.tensor([[start[1]]])),
        (torch.tensor([[current[0]]]), torch.tensor([[current[1]]])),
    )
    assert float(closed_form) == pytest.approx(float(numerical), rel=2e-3, abs=1e-4)


def test_a_saturated_box_agents_stored_log_probability_is_what_a_loss_rescoring_its_action_gives():
    from trl_unlearn.agents.collection import make_collector

    torch.manual_seed(0)
    agent = make_continuous_agent(PENDULUM, 3, [-2.0], [2.0])
    last = [m for m in agent.policy.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.bias.fill_(8.0)  # pre-tanh loc about 8: tanh rounds in float32
    collector = make_collector(make_env(PENDULUM, 8, seed=0), agent, frames_per_batch=1024, total_frames=1024)
    batch = next(iter(collector)).reshape(-1)
    collector.shutdown()
    with torch.no_grad():
        rescored = agent.policy.get_dist(batch.select("observation").clone()).log_prob(batch["action"])
    assert float(batch["action"].abs().max()) > 1.99999  # saturated
    # TanhNormal's own scoring of its last draw differed by up to 3.8 nats here.
    torch.testing.assert_close(batch["action_log_prob"], rescored, rtol=0, atol=1e-5)


def test_a_critic_of_candidates_values_each_state_and_action_as_one_input():
    critics = CriticEnsemble(4, 1, signals=2, members=3, candidates=True)
    inputs = torch.randn(7, 5, 4)  # 7 states, 5 candidate actions each
    q = critics.predict(inputs)
    assert q.shape == (3, 7, 2, 5)
    one = critics.predict(inputs[:, 2:3])
    torch.testing.assert_close(q[..., 2:3], one)


def test_weighted_candidates_pull_the_policy_to_their_weighted_mean():
    """The M-step's known answer: for a normal with a free mean, the weighted likelihood peaks
    at the weighted mean of the candidates (before the tanh)."""
    torch.manual_seed(3)
    agent = make_continuous_agent(PENDULUM, 3, [-2.0], [2.0])
    observation = torch.zeros(1, 3)
    pre_tanh = torch.tensor([[-1.0], [0.0], [1.0]])  # three candidates
    candidates = (2.0 * torch.tanh(pre_tanh)).unsqueeze(0)  # [1, 3, 1]
    weights = torch.tensor([[0.1, 0.3, 0.6]])
    loss = RegionAvoidanceLoss(agent.policy)
    optimizer = torch.optim.Adam(agent.module.parameters(), lr=0.02)
    drawn = torch.zeros(1, 3)
    for _ in range(400):
        batch = TensorDict(
            {
                "observation": observation,
                "target_log_prob": weights.log(),
                "target_action": candidates,
                "sample_log_prob": drawn,
            },
            [1],
        )
        out = loss(batch)
        optimizer.zero_grad()
        out["loss_distill"].backward()
        optimizer.step()
    loc, _ = policy_parameters(agent, observation)
    assert float(loc) == pytest.approx(float((weights * pre_tanh.T).sum()), abs=0.02)


def test_tilting_uniform_candidates_spends_the_kl_budget_on_the_costly_ones():
    """K candidates drawn from π carry weight 1/K each; the edit moves weight off the costly ones."""
    log_uniform = torch.full((200, 4), math.log(0.25))
    cost = torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(200, 4)
    advantage = cost - cost.mean(-1, keepdim=True)
    target, _ = edit_target(log_uniform, advantage, 0.05)
    kl = (target.exp() * (target - log_uniform)).sum(-1).mean()
    assert float(kl) == pytest.approx(0.05, rel=1e-3)
    assert bool((target[:, 0] < target[:, 1]).all())


def test_episodes_of_a_continuous_agent_run_in_the_vector_env():
    torch.manual_seed(4)
    agent = new_agent(env_spec(PENDULUM))
    env = make_env(PENDULUM, 3, seed=0)
    td = agent.policy(env.reset())
    assert td["action"].shape == (3, 1) and bool((td["action"].abs() <= 2.0).all())
    td, _ = env.step_and_maybe_reset(td)
    assert td["next", "observation"].shape == (3, 3)
    env.close()


PENDULUM_TINY = [
    "env=pendulum",
    "agent.total_frames=2048",
    "data.episodes=8",
    "eval.episodes=4",
    "eval.curve_episodes=2",
    "eval.every=5",
    "progress=false",
]


@pytest.mark.slow
@pytest.mark.parametrize(
    "method",
    [
        ["method=paper", "method.steps=10"],
        ["method=paper_tuned", "method.steps=10"],
        [
            "method=avoid",
            "method.steps=10",
            "method.critic_steps=50",
            "method.evaluation_steps=20",
            "method.min_evidence=0",
            "method.confidence=0",
            "method.return_tolerance=1e9",
            "method.env_steps=400",
            "method.action_samples=4",
            "region.neighbourhood=sin_theta > -0.5",
        ],
        ["method=finetune", "method.env_steps=2048"],
        ["method=retrain", "method.env_steps=2048"],
        ["method=input_edit", "method.env_steps=1200"],
        ["method=ppo_lagrangian", "method.env_steps=2048"],
    ],
    ids=["paper", "paper_tuned", "avoid", "finetune", "retrain", "input_edit", "ppo_lagrangian"],
)
def test_every_method_runs_on_pendulum_through_the_cli(method, cache_dir, tmp_path):
    result = run_cli(*PENDULUM_TINY, *method, "hydra.run.dir=run", cache=cache_dir, cwd=tmp_path)
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["env"] == PENDULUM
    for when in ("before", "after"):
        for mode in ("sampled", "deterministic"):
            assert math.isfinite(metrics[when]["modes"][mode]["return_mean"])
    # Pendulum's returns are negative: retain stability counts from the random policy's (NaN while the
    # barely trained agent is no better than it).
    assert metrics["random_return"] < 0 and "retain_stability" in metrics
    assert "FRF, sampled" in result.stdout
    if metrics["method"] == "retrain":  # a fresh agent learns its own observation statistics
        assert float(load_agent(tmp_path / "run" / "agent.pt").observation_scaler.count) > 0
    if metrics["method"] == "avoid" and not metrics["declined"]:
        assert metrics["env_steps"] <= 400
        assert metrics["gradient_steps"] == 10


def _two_step_store(agent, episodes: int, seed: int = 0):
    """Episodes of two steps: at the first, a positive action leads into the region at the second.

    The observation is ``[x, phase]``; every step pays reward 1, so no action costs return.
    """
    generator = torch.Generator().manual_seed(seed)
    x = torch.rand(episodes, generator=generator) * 2 - 1
    first = torch.stack([x, torch.zeros(episodes)], -1)
    with torch.no_grad():
        dist = agent.policy.get_dist(TensorDict({"observation": first}, [episodes]))
        torch.manual_seed(seed)
        action0 = dist.sample()
    second = torch.stack([x, torch.ones(episodes)], -1)
    action1 = torch.zeros(episodes, 1)
    enters = action0[:, 0] > 0
    observation = torch.stack([first, second], 1).reshape(-1, 2)
    action = torch.stack([action0, action1], 1).reshape(-1, 1)
    next_observation = torch.stack([second, second], 1).reshape(-1, 2)
    in_region = torch.stack([torch.zeros(episodes, dtype=torch.bool), enters], 1).reshape(-1)
    terminated = torch.tensor([False, True]).repeat(episodes).unsqueeze(-1)
    steps = TensorDict(
        {
            "observation": observation,
            "action": action,
            "episode": torch.arange(episodes).repeat_interleave(2),
            "step": torch.tensor([0, 1]).repeat(episodes),
            "next": {
                "observation": next_observation,
                "reward": torch.ones(2 * episodes, 1),
                "terminated": terminated,
                "done": terminated,
            },
        },
        [2 * episodes],
    )
    return steps, in_region


@pytest.mark.slow
def test_avoid_moves_a_box_action_away_from_the_actions_that_lead_into_the_region():
    torch.manual_seed(5)
    agent = make_continuous_agent("TwoStep-v0", 2, [-1.0], [1.0])
    steps, in_region = _two_step_store(agent, 2000)
    first_states = steps["observation"][steps["step"] == 0]

    def share_positive(current) -> float:
        with torch.no_grad():
            dist = current.policy.get_dist(TensorDict({"observation": first_states}, [first_states.shape[0]]))
            return float((dist.sample((20,)) > 0).float().mean())

    before = share_positive(agent)
    # The fitted Q evaluation as it was before issue 19: at 300 steps with today's rate and refreshes
    # (6e-4, every 50) its return estimate here spreads ±5.9% over the members, wider than the 5%
    # tolerance, and the edit is declined.
    config = AvoidanceConfig(
        steps=200,
        critic_steps=600,
        evaluation_steps=300,
        evaluation_lr=3e-4,
        evaluation_target_every=100,
        support_quantile=0.0,
        env_steps=0,
        action_samples=4,  # one action dimension needs few candidates; the default 16 took 80 s here
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AvoidanceWarning)  # a second round may find nothing more to do
        result = avoid(agent, steps, in_region, config, progress=False)
    assert result.declined is None, result.declined
    assert result.rounds[0]["kept"]
    assert 0 < result.kl_to_start <= config.kl_budget * config.rounds
    assert share_positive(agent) < before - 0.05


@pytest.mark.slow
def test_a_mujoco_agent_trains_unlearns_and_reports_with_the_extra(cache_dir, tmp_path):
    pytest.importorskip("mujoco", reason="the MuJoCo extra is not installed: pip install '.[mujoco]'")
    result = run_cli(
        "env=walker2d",
        "agent.total_frames=2048",
        "data.episodes=4",
        "eval.episodes=2",
        "eval.curve_episodes=1",
        "progress=false",
        "method=paper",
        "method.steps=5",
        # A barely trained walker sinks from its start height of 1.25 but never pitches past 0.8 rad.
        "region.expr=torso_height < 1.2",
        "hydra.run.dir=run",
        cache=cache_dir,
        cwd=tmp_path,
    )
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["env"] == "Walker2d-v5" and metrics["region"] == "torso_height < 1.2"
    assert "FRF, sampled" in result.stdout


def test_avoid_refuses_a_behaviour_of_a_box_action_in_one_line():
    from trl_unlearn.behaviours.language import Behaviour

    agent = make_continuous_agent("TwoStep-v0", 2, [-1.0], [1.0])
    steps, _ = _two_step_store(agent, 50)
    with pytest.raises(UserError, match="reads the action: use method=finetune"):
        avoid(agent, steps, Behaviour("action[0] > 0.5"), AvoidanceConfig(env_steps=0), progress=False)


def test_a_behaviour_over_time_reaches_the_critics_of_a_box_agent_with_float64_observations():
    """MuJoCo's observations are float64: the critics read them through the agent's scaler, beside
    the behaviour's running state."""
    from trl_unlearn.behaviours.language import Behaviour

    agent = make_continuous_agent("TwoStep-v0", 2, [-1.0], [1.0])
    steps, _ = _two_step_store(agent, 200)
    steps["observation"] = steps["observation"].double()
    steps["next", "observation"] = steps["next", "observation"].double()
    config = AvoidanceConfig(steps=10, critic_steps=20, evaluation_steps=10, env_steps=0, min_evidence=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AvoidanceWarning)
        result = avoid(agent, steps, Behaviour("previous(x[1] < 0.5) and x[1] > 0.5"), config, progress=False)
    assert result.critic_gradient_steps >= 20
