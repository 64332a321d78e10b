"""The methods: a module per family, and the one registry that the CLI, validation, the report and the figures read.

==================  ===================================================  =====================================
registry name       runner                                               presets (``conf/method/*.yaml``)
==================  ===================================================  =====================================
``online``          :func:`trl_unlearn.methods.online.run`               ``online``, ``ours`` (the default), ``online_lunarlander``
``avoid``           :func:`trl_unlearn.methods.avoid.run`                ``avoid``, ``avoid_lunarlander``, ``avoid_fourrooms``, ``avoid_offline``
``paper``           :func:`trl_unlearn.methods.paper.run`                ``paper``, ``paper_tuned``
``no_filter``       :func:`trl_unlearn.methods.paper.run`                ``no_filter``, ``paper_no_filter``
``random``          :func:`trl_unlearn.methods.paper.run`                ``random``, ``paper_random``
``finetune``        :func:`trl_unlearn.methods.env_ppo.run_finetune`     ``finetune``
``retrain``         :func:`trl_unlearn.methods.env_ppo.run_retrain`      ``retrain``
``input_edit``      :func:`trl_unlearn.methods.input_edit.run`           ``input_edit``
``ppo_lagrangian``  :func:`trl_unlearn.methods.env_ppo.run_lagrangian`   ``ppo_lagrangian``
``plan``            :func:`trl_unlearn.methods.plan.run`                 ``plan``
==================  ===================================================  =====================================

The registry name is what metrics.json records as ``method`` (the paper calls its objective
"ours"; here it is ``paper``, and the preset ``ours`` runs ``online``); the preset,
``method=<preset>`` on the command line, is recorded beside it as ``method_config.preset``,
and reports name a run by both (:func:`run_name`). An entry declares what the rest of the
package needs to know about its method (:class:`~trl_unlearn.methods.base.Method`: the action
spaces it handles, whether it reads the forget split or trains in the env, its lines in a
run's summary and its next step), so that no module outside ``methods/`` names a method. A
new method is a module with its config dataclass and its runner, and one :func:`register` call.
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
    Method(
        "avoid", avoid.AvoidanceConfig, avoid.run, label="avoid", colour="tab:brown", order=1,
        next_step=avoid.next_step,
    ),
    # The paper's objective at its step filter (the paper calls it "ours"; method=ours is the online method).
    *(
        Method(
            name, paper.UnlearningConfig, paper.run, label=name, colour=colour, order=order,
            reads_forget_split=True, next_step=paper.next_step,
        )
        for name, colour, order in (("paper", "tab:blue", 2), ("no_filter", "tab:orange", 3), ("random", "tab:red", 4))
    ),
    Method(
        "finetune", env_ppo.EnvPPOConfig, env_ppo.run_finetune, label="finetune", colour="tab:purple", order=5,
        trains_in_env=True,
    ),
    Method(
        "retrain", env_ppo.EnvPPOConfig, env_ppo.run_retrain, label="retrain", colour="tab:green", order=6,
        trains_in_env=True,
    ),
    Method(
        "input_edit", input_edit.InputEditConfig, input_edit.run, label="input_edit", colour="tab:gray", order=7,
        summary_lines=input_edit.summary_lines, next_step=input_edit.next_step,
    ),
    Method(
        "ppo_lagrangian", env_ppo.LagrangianConfig, env_ppo.run_lagrangian, label="ppo_lagrangian",
        colour="tab:olive", order=8, trains_in_env=True,
    ),
    Method(
        "plan", plan.PlanConfig, plan.run, label="plan", colour="tab:cyan", order=9, action_spaces=("Discrete",),
    ),
    Method(
        "online", online.OnlineConfig, online.run, label="online", colour="darkred", order=0,
        summary_lines=online.summary_lines, next_step=online.next_step,
    ),
):  # fmt: skip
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
