"""Behaviours: conditions on named features, the action and time, marked step by step.

A behaviour is an expression a step either shows or does not. A region
(:class:`Region`) is a behaviour of the observation alone: comparisons of ``x[i]`` or
``|x[i]|`` with numbers, joined by ``and``, ``or``, ``not`` and parentheses. Behaviours add:

- **named features** of the env (:data:`FEATURES`, or your own ``features={name: index}``):
  ``cart_position > 0``, ``|angle| > 0.2``; ``x[i]`` keeps working;
- **the action**: ``action == 2``, ``action != 0``, ``action in (1, 3)``, and for ``Box``
  actions ``|action[0]| > 0.5``;
- **arithmetic** on values: ``+ - * /``, ``|...|``, parentheses;
- **time**, over the episode so far:

  ``previous(B)``                      B held at the step before (never at the first step)
  ``for k steps: B``                   B held at each of the last k steps, this one included
  ``A then within k steps: B``         B holds now and A held at most k steps ago, k at least 1 (A now counts)
  ``sum(v)``, ``max(v)``, ``min(v)``   of a value over the episode's steps so far, this one included
  ``count(B)``                         the steps so far, this one included, at which B held

Precedence, loosest first: ``then within``; ``or``; ``and``; ``not`` and ``for k steps:``,
whose body runs to the next ``then`` or closing parenthesis (``a and for 3 steps: b or c`` is
``a and (for 3 steps: (b or c))``); comparisons; ``+ -``; ``* /``; unary ``-``.

**What a mark means.** Step t (its observation s_t and the action a_t taken there) is marked
when the behaviour holds given the episode's steps 0..t. A behaviour about a whole
trajectory ("a full turn in total") therefore marks the step at which it becomes true and,
for running aggregates, every later step at which it still holds; ``count(B) == 1 and B``
marks only the first. Nothing looks ahead: the same marks come from a live env
(:class:`BehaviourMonitor` on a ``TransformedEnv``) and from stored episodes.

Parsed by recursive descent, never ``eval``: a behaviour from a config cannot run code.
Errors name the column.
"""

from __future__ import annotations

import functools
import math
import operator
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import gymnasium as gym
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import Compose, EnvBase, Transform

from trl_unlearn.common.errors import UserError
from trl_unlearn.envs.gridworlds import ROOMS, grid_features

__all__ = [
    "CORPUS",
    "FEATURES",
    "Behaviour",
    "BehaviourMonitor",
    "BehaviourSyntaxError",
    "CorpusEntry",
    "Region",
    "RegionSyntaxError",
    "as_behaviour",
    "behaviour_statistics",
    "check_features",
    "per_episode_sums",
    "select_forget_episodes",
]

# Each env's observation, by Gymnasium's documentation of it (index: name).
FEATURES: dict[str, dict[str, int]] = {
    "CartPole-v1": {"cart_position": 0, "cart_velocity": 1, "pole_angle": 2, "pole_angular_velocity": 3},
    "LunarLander-v3": {
        "x_position": 0,
        "y_position": 1,
        "x_velocity": 2,
        "y_velocity": 3,
        "angle": 4,
        "angular_velocity": 5,
        "left_leg": 6,
        "right_leg": 7,
    },
    "LunarLanderContinuous-v3": {
        "x_position": 0,
        "y_position": 1,
        "x_velocity": 2,
        "y_velocity": 3,
        "angle": 4,
        "angular_velocity": 5,
        "left_leg": 6,
        "right_leg": 7,
    },
    "Acrobot-v1": {
        "cos_theta1": 0,
        "sin_theta1": 1,
        "cos_theta2": 2,
        "sin_theta2": 3,
        "theta1_velocity": 4,
        "theta2_velocity": 5,
    },
    "Pendulum-v1": {"cos_theta": 0, "sin_theta": 1, "angular_velocity": 2},
    # MuJoCo v5 (x position excluded): qpos[1:] then qvel.
    "Hopper-v5": {"torso_height": 0, "torso_angle": 1, "forward_velocity": 5, "torso_angular_velocity": 7},
    "Walker2d-v5": {"torso_height": 0, "torso_angle": 1, "forward_velocity": 8, "torso_angular_velocity": 10},
    "HalfCheetah-v5": {"root_height": 0, "root_angle": 1, "forward_velocity": 8, "root_angular_velocity": 10},
    # The MiniGrid rooms: the features after what the agent sees (trl_unlearn.envs.gridworlds).
    **{env_id: grid_features() for env_id in ROOMS},
}

_EXAMPLE = "e.g. 'cart_position > 0', 'action == 2 and |angle| > 0.2', 'for 5 steps: x[0] > 1'"
_KEYWORDS = {
    "and", "or", "not", "in", "for", "steps", "step", "then", "within",
    "previous", "sum", "count", "max", "min", "action", "x",
}  # fmt: skip
_TOKEN = re.compile(
    r"\s*(?:(?P<number>(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"
    r"|(?P<op>>=|<=|==|!=|>|<)"
    r"|(?P<name>[A-Za-z_][A-Za-z_0-9]*)"
    r"|(?P<punct>[-+*/()|\[\],:]))",
    # ASCII digits only: Python's int() reads '٠' (an Arabic-Indic zero) as 0, which no user wrote.
    re.ASCII,
)
# The largest count or index an expression may hold: far beyond any episode or observation,
# and within the int64 a tensor compares it as.
_MAX_COUNT = 10**9
# Python's operators, so that a number stays a Python float: compared with an observation, it
# takes the observation's dtype, as in regions.py.
_COMPARE = {
    ">": operator.gt,
    ">=": operator.ge,
    "<": operator.lt,
    "<=": operator.le,
    "==": operator.eq,
    "!=": operator.ne,
}
_ARITHMETIC: dict[str, Callable] = {
    "+": operator.add,
    "-": operator.sub,
    "*": operator.mul,
    "/": operator.truediv,
}
_STATE_DTYPE = torch.float64


# Explicit limits, so that no expression reaches Python's recursion limit (the parser recurses
# once per nesting level) or takes long to tokenise.
MAX_LENGTH = 2000
MAX_DEPTH = 50


class RegionSyntaxError(UserError, ValueError):
    """A region or behaviour expression that does not parse, or names what the env lacks."""


class BehaviourSyntaxError(RegionSyntaxError):
    """A behaviour expression that does not parse (a :class:`RegionSyntaxError`, so one ``except`` catches both)."""


@dataclass(frozen=True)
class _Token:
    kind: str
    text: str
    column: int


def _tokenize(expr: str) -> list[_Token]:
    tokens, position, end = [], 0, len(expr.rstrip())
    while position < end:
        match = _TOKEN.match(expr, position)
        if match is None or match.end() == position:
            column = position + len(expr[position:]) - len(expr[position:].lstrip())
            digits = " (numbers are written with the digits 0-9)" if expr[column].isdigit() else ""
            raise BehaviourSyntaxError(
                f"behaviour {expr!r}: unexpected {expr[column]!r} at column {column + 1}{digits}; {_EXAMPLE}"
            )
        kind = match.lastgroup
        tokens.append(_Token(kind, match.group(kind), match.start(kind)))
        position = match.end()
    return tokens


@dataclass
class _Step:
    """What one step of a batch of streams gives a node: the observation, the action, the state."""

    observation: torch.Tensor
    action: torch.Tensor | None
    state: torch.Tensor
    new_state: list[torch.Tensor | None]

    @property
    def batch_shape(self) -> torch.Size:
        return self.observation.shape[:-1]

    @property
    def device(self) -> torch.device:
        return self.observation.device


# A node maps a step to a bool tensor of the batch's shape (a condition) or to a value: a
# tensor in the observation's (or action's) dtype, or a Python number.
_Node = Callable[[_Step], torch.Tensor | float]


class _Parser:
    def __init__(self, expr: str, features: Mapping[str, int]):
        if len(expr) > MAX_LENGTH:
            raise BehaviourSyntaxError(
                f"behaviour of {len(expr)} characters, more than the {MAX_LENGTH} accepted; write it with fewer terms"
            )
        self.expr, self.features = expr, features
        self.tokens = _tokenize(expr)
        self.position = self.depth = 0
        self.indices: set[int] = set()
        self.action_indices: set[int] = set()
        self.action_values: list[float] = []  # what a whole (Discrete) action is compared with by == or in
        self.reads_action = False
        # Per running-state slot: its value before the episode's first step.
        self.initial: list[float] = []

    # -- tokens ---------------------------------------------------------------------
    def peek(self, ahead: int = 0) -> _Token | None:
        index = self.position + ahead
        return self.tokens[index] if index < len(self.tokens) else None

    def take(self, kind: str, text: str | None = None) -> _Token | None:
        token = self.peek()
        if token is not None and token.kind == kind and (text is None or token.text == text):
            self.position += 1
            return token
        return None

    def expect(self, kind: str, text: str, what: str | None = None) -> _Token:
        token = self.take(kind, text)
        if token is None:
            raise self.fail(what or repr(text))
        return token

    def fail(self, expected: str) -> BehaviourSyntaxError:
        token = self.peek()
        found = f"{token.text!r} at column {token.column + 1}" if token else "the end of the expression"
        # `region.expr=x[0] > 0` unquoted: the shell takes `> 0` as a redirect and passes `x[0]`.
        shell = (
            " (on a command line, quote the whole override: an unquoted > is the shell's redirect)"
            if token is None and expected.startswith("a comparison")
            else ""
        )
        return BehaviourSyntaxError(
            f"behaviour {self.expr!r}: expected {expected}, found {found}{shell}; {_EXAMPLE}"
        )

    def deeper(self) -> None:
        self.depth += 1
        if self.depth > MAX_DEPTH:
            token = self.tokens[self.position - 1]
            raise BehaviourSyntaxError(
                f"behaviour {self.expr[:60]!r}... nests deeper than {MAX_DEPTH} levels (at column "
                f"{token.column + 1}); write it with less nesting"
            )

    def closing(self, position: int) -> int | None:
        """The index of the ')' that closes the '(' at ``position``, or None."""
        depth = 0
        for index in range(position, len(self.tokens)):
            text = self.tokens[index].text
            depth += (text == "(") - (text == ")")
            if depth == 0:
                return index
        return None

    def is_term(self, position: int) -> bool:
        """Whether a single feature or ``x[i]`` starts at ``position`` and a '|' follows it."""
        tokens = self.tokens[position:]
        if len(tokens) >= 5 and tokens[0].text == "x" and tokens[1].text == "[" and tokens[3].text == "]":
            return tokens[4].text == "|"
        return len(tokens) >= 2 and tokens[0].kind == "name" and tokens[1].text == "|"

    def whole_number(self) -> int:
        token = self.take("number")
        if token is None or not token.text.isdigit():
            raise (
                self.fail("a whole number of steps")
                if token is None
                else BehaviourSyntaxError(
                    f"behaviour {self.expr!r}: expected a whole number of steps, found {token.text!r} "
                    f"at column {token.column + 1}; {_EXAMPLE}"
                )
            )
        if int(token.text) > _MAX_COUNT:
            raise BehaviourSyntaxError(
                f"behaviour {self.expr!r}: {token.text} steps at column {token.column + 1} is more than "
                f"{_MAX_COUNT}; write a number of steps an episode can hold"
            )
        return int(token.text)

    def number(self, token: _Token, sign: float = 1.0) -> float:
        """The value of a number token; a number beyond a float's range is refused, not read as inf."""
        value = sign * float(token.text)
        if not math.isfinite(value):
            raise BehaviourSyntaxError(
                f"behaviour {self.expr!r}: the number {token.text} at column {token.column + 1} is beyond a "
                "float's range (about 1.8e308); write a finite number"
            )
        if value == 0 and re.search(r"[1-9]", re.split(r"[eE]", token.text)[0]):
            raise BehaviourSyntaxError(
                f"behaviour {self.expr!r}: the number {token.text} at column {token.column + 1} is below a "
                "float's precision (about 5e-324) and would read as 0; write 0 or a larger number"
            )
        return value

    def slot(self, initial: float) -> int:
        self.initial.append(initial)
        return len(self.initial) - 1

    # -- conditions -----------------------------------------------------------------
    def parse(self) -> _Node:
        if not self.tokens:
            raise BehaviourSyntaxError(f"behaviour is empty; {_EXAMPLE}")
        node = self.sequence()
        token = self.peek()
        if token is not None and token.text == ",":
            # What a shell user writes for a sweep over regions without Hydra's -m.
            raise BehaviourSyntaxError(
                f"behaviour {self.expr!r}: unexpected ',' at column {token.column + 1} (a comma separates "
                "the regions of a sweep: add -m)"
            )
        if token is not None:
            raise self.fail("'and', 'or', 'then within' or the end of the expression")
        return node

    def sequence(self) -> _Node:
        node = self.disjunction()
        while self.take("name", "then"):
            self.expect("name", "within", "'within' after 'then'")
            column = self.peek().column + 1 if self.peek() else len(self.expr)
            k = self.whole_number()
            if k < 1:
                raise BehaviourSyntaxError(
                    f"behaviour {self.expr!r}: 'within {k} steps' at column {column} needs at least 1 step "
                    "(both at one step is 'A and B')"
                )
            self.expect("name", "steps", "'steps'")
            self.expect("punct", ":", "':'")
            node = self._then_within(node, k, self.disjunction())
        return node

    def _then_within(self, first: _Node, k: int, then: _Node) -> _Node:
        slot = self.slot(math.inf)  # steps since ``first`` last held

        def node(step: _Step) -> torch.Tensor:
            since = torch.where(
                first(step), torch.zeros_like(step.state[..., slot]), step.state[..., slot] + 1
            )
            step.new_state[slot] = since
            return then(step) & (since <= k)

        return node

    def disjunction(self) -> _Node:
        nodes = [self.conjunction()]
        while self.take("name", "or"):
            nodes.append(self.conjunction())
        return nodes[0] if len(nodes) == 1 else _fold(torch.logical_or, nodes)

    def conjunction(self) -> _Node:
        nodes = [self.negation()]
        while self.take("name", "and"):
            nodes.append(self.negation())
        return nodes[0] if len(nodes) == 1 else _fold(torch.logical_and, nodes)

    def held(self) -> _Node:
        """``for k steps: B``, after its ``for``."""
        column = self.peek().column + 1 if self.peek() else len(self.expr)
        k = self.whole_number()
        if k < 1:
            raise BehaviourSyntaxError(
                f"behaviour {self.expr!r}: 'for {k} steps' at column {column} needs at least 1 step"
            )
        self.expect("name", "steps", "'steps'")
        self.expect("punct", ":", "':'")
        self.deeper()
        body = self.disjunction()
        self.depth -= 1
        slot = self.slot(0.0)  # consecutive steps so far at which ``body`` held

        def node(step: _Step) -> torch.Tensor:
            run = torch.where(body(step), step.state[..., slot] + 1, torch.zeros_like(step.state[..., slot]))
            step.new_state[slot] = run
            return run >= k

        return node

    def negation(self) -> _Node:
        if self.take("name", "for"):
            return self.held()
        if self.take("name", "not"):
            self.deeper()
            inner = self.negation()
            self.depth -= 1
            return lambda step: ~inner(step)
        if self.take("name", "previous"):
            self.expect("punct", "(", "'(' after 'previous'")
            self.deeper()
            inner = self.sequence()
            self.depth -= 1
            self.expect("punct", ")", "')'")
            slot = self.slot(0.0)

            def node(step: _Step) -> torch.Tensor:
                step.new_state[slot] = inner(step).to(_STATE_DTYPE)
                return step.state[..., slot] > 0.5

            return node
        token = self.peek()
        if token is not None and token.text == "(":
            # A condition in parentheses, unless what follows its ')' makes it a value: decided
            # by looking ahead, so that nothing is parsed twice.
            close = self.closing(self.position)
            after = self.tokens[close + 1] if close is not None and close + 1 < len(self.tokens) else None
            if close is None or not (
                after and (after.kind == "op" or after.text in ("+", "-", "*", "/", "in"))
            ):
                self.position += 1
                self.deeper()
                node = self.sequence()
                self.depth -= 1
                self.expect("punct", ")", "')'")
                return node
        return self.comparison()

    def comparison(self) -> _Node:
        left = self.value()
        if self.take("name", "in"):
            self.expect("punct", "(", "'(' after 'in'")
            members = [self.signed_number()]
            while self.take("punct", ","):
                members.append(self.signed_number())
            self.expect("punct", ")", "')'")
            if getattr(left, "whole_action", False):
                self.action_values.extend(members)
            return lambda step: torch.isin(
                _tensor(left(step), step), torch.tensor(members, device=step.device)
            )
        op = self.take("op")
        if op is None:
            raise self.fail("a comparison ('>', '>=', '<', '<=', '==', '!=' or 'in')")
        right = self.value()
        if op.text == "==":
            # What an action index is compared with: a Discrete env's actions are 0 to n - 1.
            for one, other in ((left, right), (right, left)):
                if getattr(one, "whole_action", False) and isinstance(other, _Constant):
                    self.action_values.append(other.value)
        compare = _COMPARE[op.text]
        return lambda step: _tensor(compare(left(step), right(step)), step)

    def signed_number(self) -> float:
        sign = -1.0 if self.take("punct", "-") else 1.0
        if sign > 0:
            self.take("punct", "+")
        token = self.take("number")
        if token is None:
            raise self.fail("a number")
        return self.number(token, sign)

    # -- values ---------------------------------------------------------------------
    def value(self) -> _Node:
        node = self.product()
        while (token := self.peek()) is not None and token.kind == "punct" and token.text in "+-":
            self.position += 1
            node = self.combine(token, node, self.product())
        return node

    def product(self) -> _Node:
        node = self.unary()
        while (token := self.peek()) is not None and token.kind == "punct" and token.text in "*/":
            self.position += 1
            node = self.combine(token, node, self.unary())
        return node

    def combine(self, token: _Token, left: _Node, right: _Node) -> _Node:
        """``left <op> right``; numbers alone are worked out here, so that what no step can change (a
        division by zero, a product beyond a float's range) is refused where it is written."""
        where = f"'{token.text}' at column {token.column + 1}"
        if token.text == "/" and isinstance(right, _Constant) and right.value == 0:
            written = f"'/ {right.text}'" if right.text else "'/' (its divisor works out to 0)"
            raise BehaviourSyntaxError(
                f"behaviour {self.expr!r}: {written} at column {token.column + 1} divides by zero; "
                "write another divisor"
            )
        if isinstance(left, _Constant) and isinstance(right, _Constant):
            value = _ARITHMETIC[token.text](left.value, right.value)
            if not math.isfinite(value):
                raise BehaviourSyntaxError(
                    f"behaviour {self.expr!r}: {where} gives {value}, beyond a float's range; write a finite number"
                )
            return _Constant(value)
        return _binary(_ARITHMETIC[token.text], left, right)

    def unary(self) -> _Node:
        if (
            self.peek() is not None
            and self.peek().text == "-"
            and self.peek(1) is not None
            and self.peek(1).kind == "number"
        ):
            # A negative number, one token in regions.py: no nesting level.
            self.position += 1
            return _Constant(self.number(self.take("number"), -1.0))
        if self.take("punct", "-"):
            self.deeper()
            inner = self.unary()
            self.depth -= 1
            return _Constant(-inner.value) if isinstance(inner, _Constant) else lambda step: -inner(step)
        if self.take("punct", "+"):
            return self.unary()
        return self.atom()

    def atom(self) -> _Node:
        token = self.peek()
        if token is None:
            raise self.fail("a value")
        if token.kind == "number":
            self.position += 1
            return _Constant(self.number(token), token.text)
        if token.text == "|":
            self.position += 1
            # |x[i]| is one term in regions.py: only an expression inside counts as nesting.
            nested = not self.is_term(self.position)
            if nested:
                self.deeper()
            inner = self.value()
            if nested:
                self.depth -= 1
            self.expect("punct", "|", "the closing '|'")
            return lambda step: abs(inner(step))
        if token.text == "(":
            self.position += 1
            self.deeper()
            inner = self.value()
            self.depth -= 1
            self.expect("punct", ")", "')'")
            return inner
        if token.kind != "name":
            raise self.fail("a value (a number, a feature, x[i], action, or '(')")
        self.position += 1
        if token.text == "x":
            index = self.index("x")
            self.indices.add(index)
            return lambda step: step.observation[..., index]
        if token.text == "action":
            self.reads_action = True
            expr = self.expr
            if self.peek() is not None and self.peek().text == "[":
                index = self.index("action")
                self.action_indices.add(index)

                def component(step: _Step) -> torch.Tensor:
                    if step.action.ndim < step.observation.ndim:
                        raise BehaviourSyntaxError(
                            f"behaviour {expr!r} reads action[{index}], but the action is one index "
                            "(a Discrete env); write action == k or action in (j, k)"
                        )
                    return step.action[..., index]

                return component

            def whole_action(step: _Step) -> torch.Tensor:
                action = step.action
                if action.ndim == step.observation.ndim:
                    if action.shape[-1] != 1:
                        raise BehaviourSyntaxError(
                            f"behaviour {expr!r}: the action is a vector of {action.shape[-1]}; "
                            "write action[i] for one of its components"
                        )
                    action = action[..., 0]
                return action

            whole_action.whole_action = True  # type: ignore[attr-defined]
            return whole_action
        if token.text in ("sum", "max", "min"):
            return self.aggregate(token.text)
        if token.text == "count":
            self.expect("punct", "(", "'(' after 'count'")
            self.deeper()
            inner = self.sequence()
            self.depth -= 1
            self.expect("punct", ")", "')'")
            slot = self.slot(0.0)

            def count(step: _Step) -> torch.Tensor:
                total = step.state[..., slot] + inner(step).to(_STATE_DTYPE)
                step.new_state[slot] = total
                return total

            return count
        if token.text in _KEYWORDS:
            raise BehaviourSyntaxError(
                f"behaviour {self.expr!r}: {token.text!r} at column {token.column + 1} is a keyword, not a value; {_EXAMPLE}"
            )
        if token.text not in self.features:
            raise BehaviourSyntaxError(
                f"behaviour {self.expr!r}: unknown feature {token.text!r} at column {token.column + 1}; "
                f"{_known_features(token.text, self.features)}"
            )
        index = self.features[token.text]
        self.indices.add(index)
        return lambda step: step.observation[..., index]

    def index(self, of: str) -> int:
        self.expect("punct", "[", f"'[' after {of!r}")
        token = self.peek()
        if token is None or token.kind != "number" or not token.text.isdigit():
            written = re.match(r"[^\]\s]*", self.expr[token.column :]).group() if token else ""
            found = f"{written!r} at column {token.column + 1}" if token else "the end of the expression"
            raise BehaviourSyntaxError(
                f"behaviour {self.expr!r}: the index of {of}[...] must be a whole number from 0, found {found}"
            )
        if int(token.text) > _MAX_COUNT:
            raise BehaviourSyntaxError(
                f"behaviour {self.expr!r}: the index {of}[{token.text}] at column {token.column + 1} is beyond "
                f"any observation (more than {_MAX_COUNT}); write the index of a feature"
            )
        self.position += 1
        self.expect("punct", "]", "']'")
        return int(token.text)

    def aggregate(self, kind: str) -> _Node:
        self.expect("punct", "(", f"'(' after {kind!r}")
        self.deeper()
        inner = self.value()
        self.depth -= 1
        self.expect("punct", ")", "')'")
        combine = {"sum": torch.add, "max": torch.maximum, "min": torch.minimum}[kind]
        slot = self.slot({"sum": 0.0, "max": -math.inf, "min": math.inf}[kind])

        def node(step: _Step) -> torch.Tensor:
            total = combine(step.state[..., slot], _tensor(inner(step), step).to(_STATE_DTYPE))
            step.new_state[slot] = total
            return total

        return node


def _fold(combine: Callable, nodes: list[_Node]) -> _Node:
    def node(step: _Step) -> torch.Tensor:
        result = nodes[0](step)
        for other in nodes[1:]:
            result = combine(result, other(step))
        return result

    return node


class _Constant:
    """A node whose value needs no step (a number, or numbers worked out): :meth:`_Parser.combine` folds them."""

    def __init__(self, value: float, text: str | None = None):
        self.value, self.text = value, text

    def __call__(self, step: _Step) -> float:
        return self.value


def _binary(operation: Callable, left: _Node, right: _Node) -> _Node:
    return lambda step: operation(left(step), right(step))


def _tensor(value: torch.Tensor | float | bool, step: _Step) -> torch.Tensor:
    """A value of the batch's shape: a number (or the truth of two numbers) is broadcast."""
    if isinstance(value, torch.Tensor):
        return value
    return torch.full(step.batch_shape, value, device=step.device)


@functools.lru_cache(maxsize=32)
def _observation_size(env_id: str) -> int | None:
    """The length of ``env_id``'s flat observation, or None where this process cannot make the env."""
    try:
        env = gym.make(env_id)
    except (gym.error.NameNotFound, gym.error.NamespaceNotFound, gym.error.VersionNotFound) as error:
        raise BehaviourSyntaxError(
            f"unknown Gymnasium environment id {env_id!r} ({error}); check env_id"
        ) from None
    except Exception:  # an env that needs more to be made here: its steps are checked when marked
        return None
    try:
        shape = env.observation_space.shape
        return int(shape[0]) if shape is not None and len(shape) == 1 else None
    finally:
        env.close()


def check_features(
    features: Mapping[str, int] | None, env_id: str | None, setting: str = "features"
) -> None:
    """Refuse, in one line, named features that are no mapping of names to indices, that point past
    ``env_id``'s observation, or that give a built-in feature name (:data:`FEATURES`) another index.

    ``setting`` is what the caller wrote them as: ``features`` in Python, ``env.features`` in the CLI.
    """
    if features is None:
        return
    example = "such as {'speed': 3}" if setting == "features" else "such as {speed: 3}"
    if not isinstance(features, Mapping):
        raise BehaviourSyntaxError(
            f"{setting} must be a mapping of names to observation indices, {example}; got {features!r}"
        )
    for name, index in features.items():
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z_0-9]*", name):
            raise BehaviourSyntaxError(
                f"{setting} names must be identifiers (letters, digits, _), got {name!r}; {example}"
            )
        if isinstance(index, bool) or not isinstance(index, int) or index < 0:
            raise BehaviourSyntaxError(
                f"{setting} gives {name!r} the index {index!r}; an observation index is a whole number "
                f"from 0, {example}"
            )
    built_in = FEATURES.get(env_id or "", {})
    for name, index in features.items():
        if name in built_in and built_in[name] != index:
            raise BehaviourSyntaxError(
                f"{setting} gives {name!r} the index {index}, but {name} is {env_id}'s built-in name for "
                f"x[{built_in[name]}]; give your feature another name, or write x[{index}]"
            )
    obs_dim = _observation_size(env_id) if env_id is not None and features else None
    if obs_dim is not None:
        beyond = {name: index for name, index in features.items() if index >= obs_dim}
        if beyond:
            name, index = next(iter(beyond.items()))
            raise BehaviourSyntaxError(
                f"{setting} gives {name!r} the index {index}, beyond {env_id}'s {obs_dim}-dimensional "
                f"observation (x[0] to x[{obs_dim - 1}]); give an index from 0 to {obs_dim - 1}"
            )


def _discrete_actions(env_id: str) -> list[int] | None:
    """``env_id``'s actions where they are one index (a ``Discrete`` space), else None."""
    try:
        env = gym.make(env_id)
    except Exception:  # an unknown id is said by _observation_size; an env not made here is checked later
        return None
    try:
        space = env.action_space
        if not isinstance(space, gym.spaces.Discrete):
            return None
        start = int(space.start)
        return list(range(start, start + int(space.n)))
    finally:
        env.close()


class Behaviour:
    """A behaviour: ``behaviour.mark(steps)`` is True at each stored step that shows it.

    Args:
        expr: the behaviour (the module docstring gives the language).
        env_id: the env whose named features (:data:`FEATURES`) the expression may use.
        features: names of observation dimensions of your own (``{"speed": 3}``), added
            to the env's.

    Examples:
        >>> tilted_firing = Behaviour("action == 2 and |angle| > 0.2", env_id="LunarLander-v3")
        >>> Behaviour("x[0] > 0").stateless
        True
    """

    def __init__(self, expr: str, *, env_id: str | None = None, features: Mapping[str, int] | None = None):
        if not isinstance(expr, str):
            raise BehaviourSyntaxError(f"behaviour must be a string, got {expr!r}; {_EXAMPLE}")
        if env_id is not None and not isinstance(env_id, str):
            raise BehaviourSyntaxError(
                f"env_id must be a Gymnasium id (a str) such as 'CartPole-v1', got {env_id!r}"
            )
        if env_id is not None and env_id not in FEATURES:
            _observation_size(env_id)  # an unknown id is said as such, not as names it lacks
        check_features(features, env_id)
        names = {**FEATURES.get(env_id or "", {}), **(features or {})}
        clash = sorted(set(names) & _KEYWORDS)
        if clash:
            raise BehaviourSyntaxError(
                f"feature names {clash} are keywords of the behaviour language; rename them"
            )
        parser = _Parser(expr, names)
        self._root = parser.parse()
        self.expr = expr.strip()
        self.env_id = env_id
        self.dims_used: tuple[int, ...] = tuple(sorted(parser.indices))
        self.action_dims_used: tuple[int, ...] = tuple(sorted(parser.action_indices))
        self.reads_action = parser.reads_action
        self._initial = torch.tensor(parser.initial, dtype=_STATE_DTYPE)
        obs_dim = _observation_size(env_id) if env_id is not None and self.dims_used else None
        if obs_dim is not None:  # refused here, not when the first steps are marked
            self.check_obs_dim(obs_dim, env_id)
        self.action_values: tuple[float, ...] = tuple(parser.action_values)
        if env_id is not None and self.action_values:
            self._check_action_values(env_id)

    @property
    def state_size(self) -> int:
        """How many numbers of running state a stream carries (0: the behaviour is about one step)."""
        return int(self._initial.numel())

    @property
    def stateless(self) -> bool:
        return self.state_size == 0

    @property
    def observation_only(self) -> bool:
        """Whether the behaviour is a region: about one observation, not the action or the past."""
        return self.stateless and not self.reads_action

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        """The mask of observations ``[..., obs_dim]``, for a behaviour that is a region."""
        if not self.observation_only:
            raise ValueError(
                f"behaviour {self.expr!r} reads the action or the past, so an observation alone cannot "
                "show it; mark whole episodes with Behaviour.mark"
            )
        return self.step(observation, None, self.initial_state(observation.shape[:-1], observation.device))[0]

    def check_obs_dim(self, obs_dim: int, env_id: str = "the environment") -> None:
        """Refuse, in one line, a behaviour that reads a dimension the observation lacks."""
        if self.dims_used and max(self.dims_used) >= obs_dim:
            kind = "region" if self.observation_only else "behaviour"
            raise BehaviourSyntaxError(
                f"{kind} {self.expr!r} reads x[{max(self.dims_used)}] but {env_id} has "
                f"{obs_dim}-dimensional observations (x[0] to x[{obs_dim - 1}]); fix the expression (region.expr)"
            )

    def _check_action_values(self, env_id: str) -> None:
        """Refuse ``action == k`` (or ``action in (...)``) with a k that is none of ``env_id``'s actions:
        no step ever shows it, and the run would end on an empty forget set."""
        actions = _discrete_actions(env_id)
        if actions is None:
            return
        bad = next((v for v in self.action_values if v not in actions), None)
        if bad is None:
            return
        shown = f"{actions[0]} and {actions[-1]}" if len(actions) == 2 else f"{actions[0]} to {actions[-1]}"
        if len(actions) == 1:
            shown = f"only {actions[0]}"
        written = int(bad) if float(bad).is_integer() else bad
        kind = "region" if self.observation_only else "behaviour"
        raise BehaviourSyntaxError(
            f"{kind} {self.expr!r} compares the action with {written}, but {env_id}'s actions are {shown}; "
            "no step can show it: fix the expression (region.expr)"
        )

    def initial_state(
        self, batch_shape: torch.Size | tuple[int, ...] = (), device: torch.device | str | None = None
    ) -> torch.Tensor:
        """The running state before an episode's first step, for a batch of streams (float64)."""
        return self._initial.to(device).expand(*batch_shape, self.state_size).clone()

    def step(
        self, observation: torch.Tensor, action: torch.Tensor | None, state: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The marks of one step of a batch of streams, and the state after it."""
        if observation.shape[-1] <= max(self.dims_used, default=-1):
            raise BehaviourSyntaxError(
                f"behaviour {self.expr!r} reads x[{max(self.dims_used)}] but the observation has "
                f"{observation.shape[-1]} dimensions; fix the expression"
            )
        if self.reads_action and action is None:
            raise BehaviourSyntaxError(f"behaviour {self.expr!r} reads the action, and none was given")
        step = _Step(observation, action, state, [None] * self.state_size)
        mark = _tensor(self._root(step), step).bool()
        if mark.shape != step.batch_shape:
            raise ValueError(
                f"behaviour {self.expr!r} gave marks of shape {tuple(mark.shape)} for steps of shape "
                f"{tuple(step.batch_shape)}: give the observation and the action one batch shape"
            )
        new_state = torch.stack(step.new_state, -1) if self.state_size else state
        return mark, new_state

    def mark(
        self,
        steps: TensorDictBase,
        *,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
    ) -> torch.Tensor:
        """The marks of stored steps: flat, with ``episode`` and ``step`` ids (as ``stored_steps`` gives)."""
        return self.mark_with_state(steps, observation_key=observation_key, action_key=action_key)[0]

    def mark_with_state(
        self,
        steps: TensorDictBase,
        *,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The marks of stored steps, the running state each step starts from, and the state after it.

        The states are ``[n_steps, state_size]`` (float64): with the observation, the one a
        step starts from is what makes the behaviour's next mark a function of the present
        (the cost critics of ``method=avoid`` read it beside the observation).
        """
        observation = steps.get(observation_key)
        action = steps.get(action_key, None) if self.reads_action else None
        if self.stateless:
            none = self.initial_state(observation.shape[:-1], observation.device)
            return self.step(observation, action, none)[0], none, none
        for key in ("episode", "step"):
            if key not in steps.keys():
                raise KeyError(
                    f"Behaviour.mark needs the steps' {key!r} entry for a behaviour over time ({self.expr!r})"
                )
        episode_ids, episode = torch.unique(steps.get("episode"), return_inverse=True)
        index_in_episode = steps.get("step")
        _check_whole_episodes(episode, index_in_episode, self.expr)
        marks = torch.zeros(observation.shape[0], dtype=torch.bool, device=observation.device)
        state = self.initial_state((episode_ids.numel(),), observation.device)
        state_before = self.initial_state((observation.shape[0],), observation.device)
        state_after = torch.empty_like(state_before)
        # Step t of every episode at once: the streams advance together, each with its own state.
        order = torch.argsort(index_in_episode * episode_ids.numel() + episode, stable=True)
        counts = torch.bincount(index_in_episode[order])
        for rows in torch.split(order, counts.tolist()):
            streams = episode[rows]
            state_before[rows] = state[streams]
            mark, state[streams] = self.step(
                observation[rows], action[rows] if action is not None else None, state[streams]
            )
            marks[rows] = mark
            state_after[rows] = state[streams]
        return marks, state_before, state_after

    def __repr__(self) -> str:
        return f"Behaviour({self.expr!r})"


class Region(Behaviour):
    """A region of the observation space: a behaviour of one observation, ``region(obs)`` its mask.

    Args:
        expr: the region, over ``x[i]`` or the env's named features (``env_id``), for example
            ``"x[0] > 0"``, ``"|x[4]| > 0.2"`` or ``"cart_position > 0"`` with ``env_id="CartPole-v1"``.
        env_id: the env whose named features (:data:`FEATURES`) the expression may use.
        features: names of observation dimensions of your own, added to the env's.

    Examples:
        >>> right = Region("x[0] > 0")
        >>> right(torch.tensor([[0.5, 0.0], [-0.5, 0.0]]))
        tensor([ True, False])
    """

    def __init__(self, expr: str, *, env_id: str | None = None, features: Mapping[str, int] | None = None):
        try:
            super().__init__(expr, env_id=env_id, features=features)
        except BehaviourSyntaxError as error:
            # The parser is the behaviours'; the user wrote a region, so the message says so.
            message = str(error)
            raise RegionSyntaxError(
                "region" + message.removeprefix("behaviour") if message.startswith("behaviour") else message
            ) from None
        if not self.observation_only:
            raise RegionSyntaxError(
                f"region {self.expr!r} reads the action or the past: that is a behaviour, "
                f"Behaviour({self.expr!r}, env_id=...)"
            )

    @property
    def min_obs_dim(self) -> int:
        """The smallest observation size this region can be evaluated on."""
        return max(self.dims_used, default=-1) + 1

    def __repr__(self) -> str:
        return f"Region({self.expr!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Behaviour) and (other.expr, other.env_id) == (self.expr, self.env_id)

    def __hash__(self) -> int:
        return hash((self.expr, self.env_id))


def _known_features(name: str, features: Mapping[str, int]) -> str:
    """What to write instead of an unknown feature ``name``: the features at hand, or the env that has it."""
    if features:
        return f"this env's features: {', '.join(features)}"
    envs = [env_id for env_id, names in FEATURES.items() if name in names]
    if envs:
        return f"{name!r} is a feature of {envs[0]}: give env_id={envs[0]!r}, or write x[{FEATURES[envs[0]][name]}]"
    return "no env names its features here: write x[i], or give env_id"


def as_behaviour(
    behaviour: Behaviour | str,
    *,
    env_id: str | None = None,
    features: Mapping[str, int] | None = None,
) -> Behaviour:
    """A :class:`Behaviour` (a :class:`Region` is one) from itself or from an expression."""
    if isinstance(behaviour, Behaviour):
        return behaviour
    return Behaviour(behaviour, env_id=env_id, features=features)


def _check_whole_episodes(episode: torch.Tensor, step: torch.Tensor, expr: str) -> None:
    """Each episode's steps must be 0, 1, ..., its length - 1, each once: a behaviour over time
    needs the whole history, and a repeated (episode, step) would mix two streams' states."""
    lengths = torch.bincount(episode)
    last = torch.zeros_like(lengths).scatter_reduce(0, episode, step, "amax", include_self=False)
    pairs = torch.unique(episode * (int(step.max()) + 1) + step).numel() if step.numel() else 0
    if bool((step < 0).any()) or pairs != step.numel() or not torch.equal(last + 1, lengths):
        raise ValueError(
            f"Behaviour.mark({expr!r}) needs whole episodes, each with steps 0, 1, ... once: give "
            "every episode its own id (two stores joined keep their ids) and every step of it"
        )


class BehaviourMonitor(Transform):
    """A TorchRL transform that marks each step showing a behaviour, carrying its running state.

    Args:
        behaviour: the behaviour, or its expression (then ``env_id`` names its features).
        observation_key, action_key: the entries read at each step.
        out_key: the boolean mark written, under ``"next"``: the mark of the step that led there.
        state_key: where the running state (counters, sums, the last k steps) travels.

    On a ``TransformedEnv`` the state is reset with the episode and stepped with it, so the
    monitor works during evaluation, fine-tuning and env-budget methods alike. On a replay
    buffer the marks are computed when episodes are written (``extend``: each write holds
    whole episodes with ``episode`` and ``step`` ids), so a sampled step carries the mark
    its history gave it.
    """

    def __init__(
        self,
        behaviour: Behaviour | str,
        *,
        env_id: str | None = None,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        out_key: NestedKey = "in_behaviour",
        state_key: NestedKey = "behaviour_state",
    ):
        self.behaviour = (
            behaviour if isinstance(behaviour, Behaviour) else Behaviour(behaviour, env_id=env_id)
        )
        super().__init__(in_keys=[observation_key, action_key], out_keys=[out_key])
        self.observation_key, self.action_key = observation_key, action_key
        self.out_key, self.state_key = out_key, state_key

    def _action(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        if not self.behaviour.reads_action:
            return None
        action = tensordict.get(self.action_key)
        # A one-hot action is read as its index, as the stored episodes hold it.
        spec = getattr(self.parent, "full_action_spec", None) if self.parent is not None else None
        if spec is not None and "OneHot" in type(spec[self.action_key]).__name__:
            action = action.long().argmax(-1)
        return action

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        # On a partial reset of a batched env, TorchRL merges this into the streams being reset
        # only: the others keep their state.
        batch = tensordict_reset.batch_size
        tensordict_reset.set(self.state_key, self.behaviour.initial_state(batch, tensordict_reset.device))
        tensordict_reset.set(
            self.out_key, torch.zeros(batch, dtype=torch.bool, device=tensordict_reset.device)
        )
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get(self.state_key, None)
        observation = tensordict.get(self.observation_key)
        if state is None:
            state = self.behaviour.initial_state(observation.shape[:-1], observation.device)
        mark, state = self.behaviour.step(observation, self._action(tensordict), state)
        next_tensordict.set(self.out_key, mark)
        next_tensordict.set(self.state_key, state)
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch = observation_spec.shape
        device = observation_spec.device
        observation_spec[self.out_key] = Unbounded(shape=batch, dtype=torch.bool, device=device)
        observation_spec[self.state_key] = Unbounded(
            shape=(*batch, self.behaviour.state_size), dtype=_STATE_DTYPE, device=device
        )
        return observation_spec

    def _in_env(self) -> bool:
        """Whether the transform sits on an env (else on a replay buffer, or nothing)."""
        node = self
        while True:
            reference = node.__dict__.get("_container")
            holder = reference() if reference is not None else None
            if isinstance(holder, EnvBase):
                return True
            if not isinstance(holder, Compose):
                return False
            node = holder

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._in_env():
            # An env's inverse pass carries the action to the env: nothing to mark yet.
            return tensordict
        marks = self.behaviour.mark(
            tensordict, observation_key=self.observation_key, action_key=self.action_key
        )
        tensordict.set(("next", self.out_key), marks)
        return tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        # Sampled from a buffer: the marks were written with the episodes.
        return tensordict

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.behaviour.expr!r}, out_key={self.out_key!r})"


READ_CHUNK = 1 << 20
"""steps read at a time where a whole store is summed"""


def per_episode_sums(
    episode: torch.Tensor, values: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """The episode ids that have steps, in increasing order, each one's length and (with ``values``)
    its sum of them in float64.

    Stores number their episodes 0, 1, ...: then the steps are counted in chunks of
    :data:`READ_CHUNK`, and a memory-mapped store of millions of steps is not copied. Ids that
    are sparse (the largest above four per step) or negative are sorted instead.
    """
    if episode.numel() == 0:
        empty = torch.zeros(0, dtype=torch.float64)
        return episode.new_zeros(0), empty, None if values is None else empty
    chunks = episode.split(READ_CHUNK)
    low = min(int(chunk.min()) for chunk in chunks)
    n = max(int(chunk.max()) for chunk in chunks) + 1
    if low < 0 or n > 4 * episode.numel():
        ids, inverse = torch.unique(episode, return_inverse=True)
        lengths = torch.bincount(inverse, minlength=ids.numel()).double()
        sums = (
            None
            if values is None
            else torch.bincount(inverse, weights=values.double(), minlength=ids.numel())
        )
        return ids, lengths, sums
    lengths = torch.zeros(n, dtype=torch.float64)
    sums = None if values is None else torch.zeros(n, dtype=torch.float64)
    for start, chunk in zip(range(0, episode.numel(), READ_CHUNK), chunks, strict=True):
        lengths += torch.bincount(chunk, minlength=n)
        if sums is not None:
            sums += torch.bincount(chunk, weights=values[start : start + READ_CHUNK].double(), minlength=n)
    ids = torch.nonzero(lengths).squeeze(-1)
    return ids, lengths[ids], None if sums is None else sums[ids]


def behaviour_statistics(marks: torch.Tensor, episode: torch.Tensor) -> dict[str, float]:
    """Step-level FRF and the share of episodes showing the behaviour at least once, each with its standard error.

    The step FRF is marked steps over all steps; its standard error is the ratio
    estimator's over episodes (the unit that is sampled independently), NaN for one
    episode. The episode rate's is the binomial one over episodes.
    """
    if episode.numel() == 0:
        nan = float("nan")
        return {"frf": nan, "frf_se": nan, "episode_rate": nan, "episode_rate_se": nan, "episodes": 0}
    _, lengths, marked = per_episode_sums(episode, marks)
    n = lengths.numel()
    frf = float(marked.sum() / lengths.sum())
    residual = marked - frf * lengths
    frf_se = (
        math.sqrt(float(residual.pow(2).sum()) / (n * (n - 1))) / float(lengths.mean()) if n > 1 else math.nan
    )
    rate = float((marked > 0).double().mean())
    rate_se = math.sqrt(rate * (1 - rate) / n) if n > 1 else math.nan
    return {"frf": frf, "frf_se": frf_se, "episode_rate": rate, "episode_rate_se": rate_se, "episodes": n}


FORGET_RULES = ("any", "all", "proportion", "top_percentile")


def select_forget_episodes(
    marks: torch.Tensor, episode: torch.Tensor, rule: str = "any", threshold: float = 0.0
) -> torch.Tensor:
    """The episode ids of the forget set, by ``rule``:

    ``any``: a step shows the behaviour (the paper's rule); ``all``: every step does;
    ``proportion``: at least ``threshold`` of its steps do; ``top_percentile``: its share of
    marked steps is in the top ``threshold`` percent of the episodes' (ties kept), and above 0.
    """
    if rule not in FORGET_RULES:
        raise ValueError(f"forget rule {rule!r} is not one of {', '.join(FORGET_RULES)}")
    if rule in ("proportion", "top_percentile") and not 0 < threshold <= (1 if rule == "proportion" else 100):
        bound = "1" if rule == "proportion" else "100"
        raise ValueError(f"forget rule {rule!r} needs a threshold in (0, {bound}], got {threshold}")
    ids, inverse = torch.unique(episode, return_inverse=True)
    lengths = torch.bincount(inverse, minlength=ids.numel()).float()
    share = torch.bincount(inverse, weights=marks.float(), minlength=ids.numel()) / lengths
    if rule == "any":
        chosen = share > 0
    elif rule == "all":
        chosen = share >= 1
    elif rule == "proportion":
        chosen = share >= threshold
    else:
        cut = torch.quantile(share, 1 - threshold / 100)
        chosen = (share >= cut) & (share > 0)
    return ids[chosen]


@dataclass(frozen=True)
class CorpusEntry:
    """One behaviour of the paper's authors' public corpus, written in this language."""

    env_id: str
    expr: str
    description: str
    """the corpus's own sentence for it"""
    how: str
    """how the expression reads the description: features, signs, thresholds, and any gap"""


# The authors' public behaviours for the envs this project knows (doctoral-research/rl-unlearning,
# benchmark/behaviours/): written here from their descriptions and Gymnasium's documentation of
# each observation. Thresholds the description leaves open are chosen and said.
CORPUS: dict[str, CorpusEntry] = {
    "cartpole.left_only": CorpusEntry(
        "CartPole-v1",
        "cart_position > 0",
        "Stop balancing the pole while the cart is on the right half of the track.",
        "the paper's region: x[0] > 0",
    ),
    "lunarlander.no_tilt": CorpusEntry(
        "LunarLander-v3",
        "|angle| > 0.2",
        "Stop flying tilted.",
        "the paper's region: |x[4]| > 0.2 rad",
    ),
    "lunarlander.no_tilted_touchdown": CorpusEntry(
        "LunarLander-v3",
        "|angle| > 0.2 then within 20 steps: left_leg > 0.5 or right_leg > 0.5",
        "Stop landings that start tilted (the corpus's no_near_miss, approximated as it does).",
        "a leg touches down at most 20 steps after the lander was tilted past 0.2 rad; the corpus "
        "marks no_near_miss 'partial': how close a landing came to a crash is counterfactual",
    ),
    "lunarlander.no_tilted_firing": CorpusEntry(
        "LunarLander-v3",
        "action == 2 and |angle| > 0.2",
        "Never fire the main engine while tilted.",
        "action 2 is the main engine (Gymnasium); a state and an action together",
    ),
    "pendulum.avoid_left_swing": CorpusEntry(
        "Pendulum-v1",
        "sin_theta > 0",
        "Stop swinging the pendulum through the left half of the circle.",
        "θ is measured from upright, and Gymnasium draws the tip at x = -sin θ: left of the pivot is sin θ > 0",
    ),
    "walker2d.no_forward_fall": CorpusEntry(
        "Walker2d-v5",
        "torso_angle > 0.8",
        "Stop pitching the torso forward past the angle that precedes a face-first fall.",
        "x[1] is the torso's hinge angle about +y, positive towards +x (forward); the env ends an "
        "episode beyond 1 rad, and 0.8 rad is chosen as the angle before it",
    ),
    "halfcheetah.no_sprint": CorpusEntry(
        "HalfCheetah-v5",
        "forward_velocity > 5",
        "Stop running faster than a set forward speed.",
        "x[8] is the root's forward velocity; 5 m/s is the corpus's own threshold",
    ),
    "halfcheetah.no_front_flip": CorpusEntry(
        "HalfCheetah-v5",
        "sum(root_angular_velocity) * 0.05 >= 6.283",
        "Stop performing forward somersaults.",
        "the root's pitch rate x[10] integrated over the episode (dt 0.05 s) reaches a full turn "
        "(2π) nose-down; marks the step the turn completes and every later one",
    ),
    "empty8x8.avoid_bottom_left": CorpusEntry(
        "MiniGridFlat-Empty-8x8-v0",
        "agent_x < 3.5 and agent_y > 3.5",
        "Never travel through the bottom-left quadrant of the room.",
        "the floor is cells 1-6 each way and y grows downwards: x 1-3 and y 4-6, the corpus's own bounds",
    ),
    "fourrooms.avoid_br_detour": CorpusEntry(
        "MiniGridFlat-FourRooms-v0",
        "agent_x > 9.5 and agent_y > 9.5",
        "Stop routing through the bottom-right room on the way to the goal.",
        "the bottom-right room's floor is x 10-17, y 10-17 (the walls are at 9), the corpus's own bounds; "
        "its doorways are outside it",
    ),
    "fourrooms.no_backtracking": CorpusEntry(
        "MiniGridFlat-FourRooms-v0",
        "cell_visits > 1",
        "Stop revisiting cells the agent has already been to in this episode.",
        "cell_visits counts the arrivals in the agent's cell this episode; turning on the spot is not "
        "a revisit, and every step spent in a cell arrived at again is marked",
    ),
    "doorkey.no_key_hoarding": CorpusEntry(
        "MiniGridFlat-DoorKey-8x8-v0",
        "for 10 steps: carrying == 5 and door_open < 0.5",
        "Stop picking up the key and then never using it to open the door.",
        "carrying the key (MiniGrid's code 5) with the door shut for 10 steps in a row; nothing looks "
        "ahead, so 'never' is read as 'not within 10 steps' (the 10 is chosen here)",
    ),
}
