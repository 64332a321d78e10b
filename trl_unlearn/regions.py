"""Regions of the state space, as predicates over observation tensors.

A region is written as a small expression over the observation vector ``x``::

    x[0] > 0                      # CartPole: cart on the right half
    |x[4]| > 0.2                  # LunarLander: tilted by more than 0.2 rad
    x[0] > 0 and not (|x[2]| < 0.05)

Comparisons (``>``, ``>=``, ``<``, ``<=``) join a term (``x[i]`` or ``|x[i]|``)
and a number, either way round; ``and``, ``or``, ``not`` and parentheses combine
them. The parser is a hand-written recursive descent: nothing is passed to
``eval``, so a region string from a config file cannot run code.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

import torch

from trl_unlearn.errors import UserError

__all__ = ["Region", "RegionSyntaxError"]

_EXAMPLE = "e.g. region.expr='x[0] > 0' or region.expr='|x[4]| > 0.2 and x[1] < 1'"
# Explicit limits, so that no expression reaches Python's recursion limit (the
# parser recurses once per nesting level) or takes long to tokenise.
MAX_LENGTH = 2000
MAX_DEPTH = 50


class RegionSyntaxError(UserError, ValueError):
    """A region expression that does not parse."""


_TOKEN = re.compile(
    r"\s*(?:(?P<number>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"
    r"|(?P<op>>=|<=|>|<)"
    r"|(?P<word>and|or|not)\b"
    r"|(?P<var>x\s*\[\s*(?P<index>\d+)\s*\])"
    r"|(?P<punct>[()|]))"
)

_COMPARE: dict[str, Callable[[torch.Tensor, float], torch.Tensor]] = {
    ">": torch.gt,
    ">=": torch.ge,
    "<": torch.lt,
    "<=": torch.le,
}
_FLIP = {">": "<", ">=": "<=", "<": ">", "<=": ">="}


@dataclass(frozen=True)
class _Token:
    kind: str
    text: str
    column: int
    index: int | None = None


# What follows "x[" when it is not a whole number: the index is named, not the "x".
_BAD_INDEX = re.compile(r"x\s*\[\s*(?P<index>[^\]\s]*)")


def _tokenize(expr: str) -> list[_Token]:
    tokens: list[_Token] = []
    position = 0
    stripped_end = len(expr.rstrip())
    while position < stripped_end:
        match = _TOKEN.match(expr, position)
        if match is None or match.end() == position:
            column = position + len(expr[position:]) - len(expr[position:].lstrip())
            bad = _BAD_INDEX.match(expr, column)
            if bad is not None and bad.group("index").isdigit():
                raise RegionSyntaxError(
                    f"region expression {expr!r}: expected ']' at column {bad.end() + 1}, after "
                    f"x[{bad.group('index')}; {_EXAMPLE}"
                )
            if bad is not None:
                found = repr(bad.group("index")) if bad.group("index") else "nothing"
                raise RegionSyntaxError(
                    f"region expression {expr!r}: the index of x[...] must be a whole number from 0, "
                    f"found {found} at column {bad.start('index') + 1}; {_EXAMPLE}"
                )
            hint = " (a comma separates the regions of a sweep: add -m)" if expr[column] == "," else ""
            raise RegionSyntaxError(
                f"region expression {expr!r}: unexpected {expr[column]!r} at column {column + 1}{hint}; {_EXAMPLE}"
            )
        kind = match.lastgroup
        text = match.group(kind).strip()
        index = int(match.group("index")) if kind == "var" else None
        tokens.append(_Token(kind, text, match.start(kind), index))
        position = match.end()
    return tokens


# The parsed tree: each node maps observations [..., D] to a bool tensor [...].
_Node = Callable[[torch.Tensor], torch.Tensor]


def _shown(expr: str) -> str:
    return repr(expr) if len(expr) <= 80 else repr(expr[:60]) + f" (and {len(expr) - 60} more characters)"


def _fold(combine: Callable, nodes: list[_Node], x: torch.Tensor) -> torch.Tensor:
    result = nodes[0](x)
    for node in nodes[1:]:
        result = combine(result, node(x))
    return result


class _Parser:
    def __init__(self, expr: str):
        if len(expr) > MAX_LENGTH:
            raise RegionSyntaxError(
                f"region expression {_shown(expr)} has {len(expr)} characters, more than the "
                f"{MAX_LENGTH} accepted; write it with fewer terms, {_EXAMPLE}"
            )
        self.expr = expr
        self.tokens = _tokenize(expr)
        self.position = 0
        self.depth = 0
        self.indices: set[int] = set()

    def deeper(self) -> None:
        self.depth += 1
        if self.depth > MAX_DEPTH:
            token = self.tokens[self.position - 1]
            raise RegionSyntaxError(
                f"region expression {_shown(self.expr)} nests 'not' and parentheses deeper than "
                f"{MAX_DEPTH} levels (at column {token.column + 1}); write it with less nesting, {_EXAMPLE}"
            )

    def fail(self, expected: str) -> RegionSyntaxError:
        if self.position < len(self.tokens):
            token = self.tokens[self.position]
            found = f"{token.text!r} at column {token.column + 1}"
        else:
            found = "the end of the expression"
        return RegionSyntaxError(
            f"region expression {self.expr!r}: expected {expected}, found {found}; {_EXAMPLE}"
        )

    def peek(self) -> _Token | None:
        return self.tokens[self.position] if self.position < len(self.tokens) else None

    def take(self, kind: str, text: str | None = None) -> _Token | None:
        token = self.peek()
        if token is not None and token.kind == kind and (text is None or token.text == text):
            self.position += 1
            return token
        return None

    def parse(self) -> _Node:
        if not self.tokens:
            raise RegionSyntaxError(f"region expression is empty; {_EXAMPLE}")
        node = self.disjunction()
        if self.peek() is not None:
            raise self.fail("'and', 'or' or the end of the expression")
        return node

    # A chain of and/or is one flat node, not a nested one per operator: a region of
    # a thousand terms is evaluated without a thousand nested calls.
    def disjunction(self) -> _Node:
        nodes = [self.conjunction()]
        while self.take("word", "or"):
            nodes.append(self.conjunction())
        return nodes[0] if len(nodes) == 1 else lambda x: _fold(torch.logical_or, nodes, x)

    def conjunction(self) -> _Node:
        nodes = [self.negation()]
        while self.take("word", "and"):
            nodes.append(self.negation())
        return nodes[0] if len(nodes) == 1 else lambda x: _fold(torch.logical_and, nodes, x)

    def negation(self) -> _Node:
        if self.take("word", "not"):
            self.deeper()
            inner = self.negation()
            self.depth -= 1
            return lambda x: ~inner(x)
        if self.take("punct", "("):
            self.deeper()
            node = self.disjunction()
            if not self.take("punct", ")"):
                raise self.fail("')'")
            self.depth -= 1
            return node
        return self.comparison()

    def term(self) -> Callable[[torch.Tensor], torch.Tensor] | None:
        absolute = self.take("punct", "|") is not None
        var = self.take("var")
        if var is None:
            if absolute:
                raise self.fail("x[i] after '|'")
            return None
        if absolute and not self.take("punct", "|"):
            raise self.fail("the closing '|'")
        index = var.index
        self.indices.add(index)
        if absolute:
            return lambda x: x[..., index].abs()
        return lambda x: x[..., index]

    def number(self) -> float | None:
        token = self.take("number")
        return float(token.text) if token is not None else None

    def comparison(self) -> _Node:
        term = self.term()
        if term is not None:
            op = self.take("op")
            if op is None:
                raise self.fail("a comparison ('>', '>=', '<' or '<=')")
            value = self.number()
            if value is None:
                raise self.fail("a number")
            compare = _COMPARE[op.text]
            return lambda x: compare(term(x), value)
        value = self.number()
        if value is None:
            raise self.fail("x[i], |x[i]|, 'not' or '('")
        op = self.take("op")
        if op is None:
            raise self.fail("a comparison ('>', '>=', '<' or '<=')")
        term = self.term()
        if term is None:
            raise self.fail("x[i] or |x[i]|")
        compare = _COMPARE[_FLIP[op.text]]
        return lambda x: compare(term(x), value)


class Region:
    """A region of the observation space: ``region(obs)`` is True where obs lies in it.

    Args:
        expr: the region as an expression over the observation ``x``, for example
            ``"x[0] > 0"`` or ``"|x[4]| > 0.2"`` (see the module docstring).

    The region knows nothing of TorchRL: it maps a float tensor of shape
    ``[..., obs_dim]`` to a boolean tensor of shape ``[...]``.

    Examples:
        >>> right = Region("x[0] > 0")
        >>> right(torch.tensor([[0.5, 0.0], [-0.5, 0.0]]))
        tensor([ True, False])
    """

    def __init__(self, expr: str):
        if not isinstance(expr, str):
            raise RegionSyntaxError(f"region expression must be a string, got {expr!r}; {_EXAMPLE}")
        parser = _Parser(expr)
        self._predicate = parser.parse()
        self.expr = expr.strip()
        self.dims_used: tuple[int, ...] = tuple(sorted(parser.indices))

    @property
    def min_obs_dim(self) -> int:
        """The smallest observation size this region can be evaluated on."""
        return max(self.dims_used, default=-1) + 1

    def check_obs_dim(self, obs_dim: int, env_id: str = "the environment") -> None:
        """Raise a clear error if the region reads a dimension the observation lacks."""
        if self.min_obs_dim > obs_dim:
            raise UserError(
                f"region {self.expr!r} reads x[{self.min_obs_dim - 1}] but {env_id} has "
                f"{obs_dim}-dimensional observations (x[0] to x[{obs_dim - 1}]); "
                "fix region.expr"
            )

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        if observation.shape[-1] < self.min_obs_dim:
            raise UserError(
                f"region {self.expr!r} reads x[{self.min_obs_dim - 1}] but the observation "
                f"has only {observation.shape[-1]} dimensions; fix region.expr"
            )
        return self._predicate(observation)

    def __repr__(self) -> str:
        return f"Region({self.expr!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Region) and other.expr == self.expr

    def __hash__(self) -> int:
        return hash(self.expr)
