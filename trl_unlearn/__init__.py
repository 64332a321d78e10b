"""trl_unlearn: make a trained RL agent unlearn a behaviour in a region of its state space.

The public API; the CLI (``python -m trl_unlearn``) is a thin layer over it:
``run(RunConfig(...), output_dir)`` is a run of the CLI's, and ``compose([...overrides])``
the config the CLI composes from the same overrides.
"""

# First, before torch and Hydra take their seconds to import: a Ctrl-C meanwhile is one line.
from trl_unlearn import _startup  # noqa: F401  (isort keeps it first)
from trl_unlearn._version import __version__  # noqa: F401  (re-exported)
from trl_unlearn.agents.agent import Agent, load_agent, make_agent, save_agent
from trl_unlearn.agents.collection import VectorEnvCollector, make_collector
from trl_unlearn.agents.evaluation import EvalResult, episode_statistics, evaluate
from trl_unlearn.agents.rollouts import collect_episodes
from trl_unlearn.agents.training import PPOConfig, train_ppo
from trl_unlearn.app.config import RunConfig, compose
from trl_unlearn.app.pipeline import run
from trl_unlearn.behaviours.language import FEATURES, Behaviour, BehaviourMonitor, Region, RegionSyntaxError
from trl_unlearn.behaviours.transforms import RegionCost, RegionMask, RegionRewardShaping
from trl_unlearn.check.env_check import EnvCheck, stored_statistics
from trl_unlearn.common.errors import UserError
from trl_unlearn.envs.vector import GymVectorEnv, make_env
from trl_unlearn.methods import REGISTRY, Method, MethodContext, MethodOutcome, register
from trl_unlearn.methods.avoid import AvoidanceConfig, AvoidanceResult, AvoidanceWarning, avoid
from trl_unlearn.methods.input_edit import InputEdit, InputEditConfig, apply_edit
from trl_unlearn.methods.objectives import (
    BehavioralUnlearningLoss,
    LagrangianPPOLoss,
    PIDMultiplier,
    RegionAvoidanceLoss,
    edit_target,
)
from trl_unlearn.methods.online import OnlineConfig, OnlineResult, online
from trl_unlearn.methods.paper import UnlearningConfig, UnlearningResult, UnlearningWarning, unlearn
from trl_unlearn.methods.plan import PlanConfig, PlanResult, PlanWarning, StateGraph, plan
from trl_unlearn.store.artefacts import get_agent, get_trajectories, load_shipped_agent
from trl_unlearn.store.trajectories import (
    ForgetRetainSplit,
    collect_trajectories,
    load_trajectories,
    region_mask,
    split_forget_retain,
    stored_steps,
)

__all__ = [
    "FEATURES",
    "REGISTRY",
    "Agent",
    "AvoidanceConfig",
    "AvoidanceResult",
    "AvoidanceWarning",
    "BehavioralUnlearningLoss",
    "Behaviour",
    "BehaviourMonitor",
    "EnvCheck",
    "EvalResult",
    "ForgetRetainSplit",
    "GymVectorEnv",
    "InputEdit",
    "InputEditConfig",
    "LagrangianPPOLoss",
    "Method",
    "MethodContext",
    "MethodOutcome",
    "OnlineConfig",
    "OnlineResult",
    "PIDMultiplier",
    "PPOConfig",
    "PlanConfig",
    "PlanResult",
    "PlanWarning",
    "Region",
    "RegionAvoidanceLoss",
    "RegionCost",
    "RegionMask",
    "RegionRewardShaping",
    "RegionSyntaxError",
    "RunConfig",
    "StateGraph",
    "UnlearningConfig",
    "UnlearningResult",
    "UnlearningWarning",
    "UserError",
    "VectorEnvCollector",
    "apply_edit",
    "avoid",
    "collect_episodes",
    "collect_trajectories",
    "compose",
    "edit_target",
    "episode_statistics",
    "evaluate",
    "get_agent",
    "get_trajectories",
    "load_agent",
    "load_shipped_agent",
    "load_trajectories",
    "make_agent",
    "make_collector",
    "make_env",
    "online",
    "plan",
    "region_mask",
    "register",
    "run",
    "save_agent",
    "split_forget_retain",
    "stored_statistics",
    "stored_steps",
    "train_ppo",
    "unlearn",
]
