"""What a method is to the rest of the package: a registry entry, and what its runner gets and gives back."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tensordict import TensorDictBase

from trl_unlearn.agents.agent import Agent
from trl_unlearn.behaviours.language import Behaviour
from trl_unlearn.store.artefacts import get_trajectories
from trl_unlearn.store.trajectories import stored_steps

if TYPE_CHECKING:  # the run's config is composed above the methods (config imports the registry)
    from trl_unlearn.app.config import RunConfig

__all__ = ["Method", "MethodContext", "MethodOutcome", "NextStep"]


@dataclass
class MethodContext:
    """What a runner gets: the starting agent, its own settings and the run's, and the run's helpers."""

    agent: Agent
    """the agent to unlearn from; a runner edits a clone, never this one"""
    config: Any
    """the method's settings, an instance of its entry's config class, seeded"""
    run: RunConfig
    """the whole run's settings (env, data, eval, seed, progress)"""
    region: Behaviour
    """the behaviour unlearned (region.expr): a region, or a behaviour over the action and time"""
    neighbourhood: Behaviour | None
    """where the policy may change (region.neighbourhood), or None for everywhere"""
    cache_dir: Path
    """the cache of agents and trajectory stores"""
    output_dir: Path
    """the run folder, for a runner's own files (a resumable checkpoint)"""
    curve_point: Callable[[Agent], dict]
    """``curve_point(agent)``: FRF and return of ``agent`` on the curve's episodes"""

    def stored_data(self) -> tuple[TensorDictBase, dict]:
        """The agent's trajectory store (cached or collected now) and its record for metrics.json."""
        data = self.run.data
        buffer, data_dir = get_trajectories(
            self.agent,
            episodes=data.episodes,
            seed=data.seed,
            cache_dir=self.cache_dir,
            path=data.path,
            progress=self.run.progress,
        )
        record = {k: v for k, v in dataclasses.asdict(data).items() if k != "path"}
        return stored_steps(buffer), {"path": str(data_dir), **record}

    def curve_recorder(
        self, losses: tuple[str, ...]
    ) -> tuple[list[dict], Callable[[int, Agent, dict], None]]:
        """A curve and the ``on_step(step, agent, losses)`` that adds to it.

        Each row is the step, :attr:`curve_point` of the agent, and each of ``losses`` rounded
        to six places (blank where the step's losses lack it: the last point of a run).
        """
        curve: list[dict] = []

        def record(step: int, agent: Agent, values: dict) -> None:
            row = {"step": step, **self.curve_point(agent)}
            row.update({key: round(values[key], 6) if key in values else "" for key in losses})
            curve.append(row)

        return curve, record


@dataclass
class MethodOutcome:
    """What a runner gives back: the unlearned agent, what it cost, its curve and its own entries for metrics.json."""

    agent: Agent
    gradient_steps: int
    env_steps: int
    curve: list[dict]
    extra: dict = field(default_factory=dict)
    judged_against: dict | None = None
    """the start's own measurement that the method judged its candidates against, where it made one
    (online's stored episodes): a run's curve.png draws it beside the evaluation's before"""


@dataclass(frozen=True)
class NextStep:
    """What a run's outcome leaves its user to do: a rerun with ``changes``, or the advice alone."""

    why: str
    """in the user's words: the comment after the command, or the whole line where there is none"""
    changes: dict[str, Any] | None = None
    """the CLI settings the rerun changes (``{"method": "ours"}``, ``{"method.env_steps": 40000}``)"""


@dataclass(frozen=True)
class Method:
    """A registry entry (:data:`trl_unlearn.methods.REGISTRY`).

    ``name`` is what metrics.json calls the method and what its config's ``name``
    field holds; ``label`` is how tables and figures name it, ``colour`` its colour in
    every figure, ``order`` its place in tables (lowest first).
    """

    name: str
    config: type
    run: Callable[[MethodContext], MethodOutcome]
    label: str
    colour: str
    order: int
    action_spaces: tuple[str, ...] = ("Discrete", "Box")
    """the action spaces its runner handles: a run refuses any other before it loads anything"""
    reads_forget_split: bool = False
    """whether it reads the forget trajectories that ``data.forget_rule`` chooses (the paper's losses)"""
    trains_in_env: bool = False
    """whether it is PPO in the env from a budget of frames: its curves are drawn over frames"""
    summary_lines: Callable[[dict], list[str]] | None = None
    """its own lines in a run's summary (indented two spaces), from the run's metrics.json"""
    next_step: Callable[[dict, bool], NextStep | None] | None = None
    """``next_step(metrics, harmed)``: what a run of it leaves the user to do, from its metrics.json and
    whether the agent handed back is worse than the start (``harmed``); None where nothing is left"""
