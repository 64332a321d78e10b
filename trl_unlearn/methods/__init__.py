"""The methods: a module per family, and the one registry that the CLI, validation, the report and the figures read.

==================  ===================================================  =====================================
registry name       runner                                               presets (``conf/method/*.yaml``)
==================  ===================================================  =====================================
``online``          :func:`trl_unlearn.methods.online.run`               ``online``, ``ours`` (the default), ``online_lunarlander``
``avoid``           :func:`trl_unlearn.methods.avoid.run`                ``avoid``, ``avoid_lunarlander``, ``avoid_fourrooms``, ``avoid_offline``
``ours``            :func:`trl_unlearn.methods.paper.run`                ``paper``, ``paper_tuned``
``no_filter``       :func:`trl_unlearn.methods.paper.run`                ``no_filter``, ``paper_no_filter``
``random``          :func:`trl_unlearn.methods.paper.run`                ``random``, ``paper_random``
``finetune``        :func:`trl_unlearn.methods.env_ppo.run`              ``finetune``
``retrain``         :func:`trl_unlearn.methods.env_ppo.run`              ``retrain``
``input_edit``      :func:`trl_unlearn.methods.input_edit.run`           ``input_edit``
``ppo_lagrangian``  :func:`trl_unlearn.methods.env_ppo.run_lagrangian`   ``ppo_lagrangian``
``plan``            :func:`trl_unlearn.methods.plan.run`                 ``plan``
==================  ===================================================  =====================================

The registry name is what metrics.json records as ``method`` (the entry ``ours`` is the
paper's name for its objective, run by the presets ``paper`` and ``paper_tuned``; the preset
``ours`` runs ``online``); the preset, ``method=<preset>`` on the command line,
is recorded beside it as ``method_config.preset``, and reports name a run by both
(:func:`run_name`). A new method is a module with its config dataclass and its
runner, and one :func:`register` call.
"""

from __future__ import annotations

import dataclasses

from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from trl_unlearn.methods import avoid, env_ppo, input_edit, online, paper, plan
from trl_unlearn.methods.base import Method, MethodContext, MethodOutcome

__all__ = [
    "REGISTRY",
    "Method",
    "MethodContext",
    "MethodOutcome",
    "colour",
    "label",
    "order",
    "register",
    "run_name",
]

REGISTRY: dict[str, Method] = {}

# Colours for methods that are run but not registered (older runs, other packages' methods).
_SPARE_COLOURS = ("tab:pink", "black", "gold", "teal")


def register(method: Method, *, preset: bool = False) -> Method:
    """Add ``method`` to :data:`REGISTRY`, and its config class to Hydra as ``method/<name>_schema``.

    A yaml preset lists ``<name>_schema`` first in its defaults, so that its values
    are checked against the config class. With ``preset=True``, ``method=<name>``
    itself runs the config's defaults, for a method that has no yaml of its own (one
    from outside the package). A config ``seed`` left at None follows the run's ``seed``.
    """
    names = {f.name for f in dataclasses.fields(method.config)}
    if "name" not in names:
        raise TypeError(f"{method.config.__name__} needs a `name` field: the registry entry that runs it")
    REGISTRY[method.name] = method
    node = OmegaConf.structured(method.config(name=method.name))
    store = ConfigStore.instance()
    store.store(group="method", name=f"{method.name}_schema", node=node)
    if preset:
        store.store(group="method", name=method.name, node=node)
    return method


for _method in (
    Method("avoid", avoid.AvoidanceConfig, avoid.run, label="avoid", colour="tab:brown", order=1),
    # The paper's objective at its step filter (the paper calls it "ours"; method=ours is the online method).
    Method("paper", paper.UnlearningConfig, paper.run, label="paper", colour="tab:blue", order=2),
    Method("no_filter", paper.UnlearningConfig, paper.run, label="no_filter", colour="tab:orange", order=3),
    Method("random", paper.UnlearningConfig, paper.run, label="random", colour="tab:red", order=4),
    Method("finetune", env_ppo.EnvPPOConfig, env_ppo.run, label="finetune", colour="tab:purple", order=5),
    Method("retrain", env_ppo.EnvPPOConfig, env_ppo.run, label="retrain", colour="tab:green", order=6),
    Method(
        "input_edit",
        input_edit.InputEditConfig,
        input_edit.run,
        label="input_edit",
        colour="tab:gray",
        order=7,
    ),
    Method(
        "ppo_lagrangian",
        env_ppo.LagrangianConfig,
        env_ppo.run_lagrangian,
        label="ppo_lagrangian",
        colour="tab:olive",
        order=8,
    ),
    Method("plan", plan.PlanConfig, plan.run, label="plan", colour="tab:cyan", order=9),
    Method("online", online.OnlineConfig, online.run, label="online", colour="darkred", order=0),
):
    register(_method)


# Registry names that runs written by an earlier release carry: their reports name them as today.
FORMER_NAMES = {"ours": "paper"}  # 0.2.0 registered the paper's objective as "ours"


def label(name: str) -> str:
    """How tables and figures name the registry entry ``name`` (an unregistered one by its name)."""
    return REGISTRY[name].label if name in REGISTRY else name


def colour(name: str) -> str:
    """The colour of ``name`` in every figure: its entry's, or a spare one for an unregistered method."""
    if name in REGISTRY:
        return REGISTRY[name].colour
    used = {m.colour for m in REGISTRY.values()}
    spare = [c for c in _SPARE_COLOURS if c not in used] or list(_SPARE_COLOURS)
    return spare[sum(map(ord, name)) % len(spare)]


def order(name: str) -> int:
    """The place of ``name`` in tables: its entry's order, unregistered methods last."""
    return (
        REGISTRY[name].order if name in REGISTRY else max((m.order for m in REGISTRY.values()), default=0) + 1
    )


def run_name(name: str, preset: str | None) -> str:
    """How a report names a run of the registry entry ``name`` made by ``method=<preset>``.

    The entry's label alone when the preset is the label (``paper``, ``avoid``), else
    the preset with the label in parentheses (``paper_tuned (paper)``, ``ours (avoid)``):
    two presets of one method are never one row or one line.
    """
    shown = label(name)
    return shown if preset in (None, shown) else f"{preset} ({shown})"
