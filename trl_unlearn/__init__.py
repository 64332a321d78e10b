"""trl_unlearn: make a trained RL agent unlearn a behaviour in a region of its state space.

The public API; the CLI (``python -m trl_unlearn``) is a thin layer over it.
"""

__version__ = "0.1.0"

from trl_unlearn.agents import Agent, load_agent, make_agent, save_agent
from trl_unlearn.avoidance import AvoidanceConfig, avoid
from trl_unlearn.collection import VectorEnvCollector, make_collector
from trl_unlearn.data import (
    ForgetRetainSplit,
    collect_trajectories,
    load_trajectories,
    region_mask,
    split_forget_retain,
    stored_steps,
)
from trl_unlearn.envs import GymVectorEnv, make_env
from trl_unlearn.errors import UserError
from trl_unlearn.evaluation import EvalResult, evaluate
from trl_unlearn.objectives import BehavioralUnlearningLoss, RegionAvoidanceLoss, edit_target
from trl_unlearn.regions import Region, RegionSyntaxError
from trl_unlearn.training import PPOConfig, train_ppo
from trl_unlearn.transforms import RegionMask, RegionRewardShaping
from trl_unlearn.unlearning import UnlearningConfig, unlearn

__all__ = [
    "Agent",
    "AvoidanceConfig",
    "BehavioralUnlearningLoss",
    "EvalResult",
    "ForgetRetainSplit",
    "GymVectorEnv",
    "PPOConfig",
    "Region",
    "RegionAvoidanceLoss",
    "RegionMask",
    "RegionRewardShaping",
    "RegionSyntaxError",
    "UnlearningConfig",
    "UserError",
    "VectorEnvCollector",
    "avoid",
    "collect_trajectories",
    "edit_target",
    "evaluate",
    "load_agent",
    "load_trajectories",
    "make_agent",
    "make_collector",
    "make_env",
    "region_mask",
    "save_agent",
    "split_forget_retain",
    "stored_steps",
    "train_ppo",
    "unlearn",
]
