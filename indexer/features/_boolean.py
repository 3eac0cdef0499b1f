"""Boolean combinations of features: a small, safe parser (no eval) and its evaluator.

Grammar, loosest binding first (C's precedence of the bitwise operators)::

    expr   := xor   ( ("|" | "or")  xor )*
    xor    := and   ( ("^" | "xor") and )*
    and    := unary ( ("&" | "and") unary )*
    unary  := ("!" | "~" | "not") unary | atom
    atom   := NAME | "(" expr ")"

NAME is a feature id or name (``F5``, ``knee_bent_right``); keywords are case-insensitive.
Example: ``"F1 & !F2 | (F3 ^ F4)"``. A syntax error is `ExprSyntaxError` (a ValueError)
naming the column where the expression goes wrong.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

__all__ = ["Expr", "ExprSyntaxError", "evaluate_expr", "parse_expr"]

_TOKEN = re.compile(r"\s*(?:(?P<name>[A-Za-z_][A-Za-z0-9_]*)|(?P<op>[()&|^!~])|(?P<bad>\S))")
_KEYWORDS = {"and": "&", "or": "|", "xor": "^", "not": "!"}


class ExprSyntaxError(ValueError):
    """A boolean feature expression does not parse."""


@dataclass(frozen=True)
class Expr:
    """A parsed expression: ``op`` is ``"ref"``, ``"!"``, ``"&"``, ``"^"`` or ``"|"``."""

    op: str
    args: tuple[Expr, ...] = ()
    name: str = ""

    def references(self) -> tuple[str, ...]:
        """Names the expression uses, in order of first appearance, without repeats."""
        if self.op == "ref":
            return (self.name,)
        seen: dict[str, None] = {}
        for arg in self.args:
            seen.update(dict.fromkeys(arg.references()))
        return tuple(seen)

    def rename(self, mapping: Callable[[str], str]) -> Expr:
        """The same expression with every name replaced by ``mapping(name)``."""
        if self.op == "ref":
            return Expr("ref", name=mapping(self.name))
        return Expr(self.op, tuple(a.rename(mapping) for a in self.args))

    def __str__(self) -> str:
        if self.op == "ref":
            return self.name
        if self.op == "!":
            inner = str(self.args[0])
            return "!" + (inner if self.args[0].op in ("ref", "!") else f"({inner})")
        return "(" + f" {self.op} ".join(str(a) for a in self.args) + ")"


def parse_expr(text: str) -> Expr:
    """Parse a boolean feature expression.

    Parameters
    ----------
    text : str
        E.g. ``"F5 & F6"`` or ``"foot_front_right and not foot_front_left"``.

    Returns
    -------
    Expr

    Raises
    ------
    ExprSyntaxError
        With the column (1-based) where parsing failed.
    """
    tokens: list[tuple[str, str, int]] = []  # (kind, value, column)
    pos = 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:  # only trailing whitespace is left
            break
        col = m.start(m.lastgroup or 0) + 1
        if m.group("bad") is not None:
            raise ExprSyntaxError(
                f"unexpected character {m.group('bad')!r} at column {col} of {text!r}; "
                "use feature ids or names with & | ^ ! ( )"
            )
        if m.group("name") is not None:
            word = m.group("name")
            if word.lower() in _KEYWORDS:
                tokens.append(("op", _KEYWORDS[word.lower()], col))
            else:
                tokens.append(("name", word, col))
        else:
            tokens.append(("op", m.group("op").replace("~", "!"), col))
        pos = m.end()
    parser = _Parser(text, tokens)
    node = parser.expr()
    if parser.i < len(tokens):
        _, value, col = tokens[parser.i]
        raise ExprSyntaxError(f"unexpected {value!r} at column {col} of {text!r}")
    return node


class _Parser:
    def __init__(self, text: str, tokens: list[tuple[str, str, int]]) -> None:
        self.text, self.tokens, self.i = text, tokens, 0

    def _peek(self) -> tuple[str, str, int] | None:
        return self.tokens[self.i] if self.i < len(self.tokens) else None

    def _binary(self, op: str, sub: Callable[[], Expr]) -> Expr:
        args = [sub()]
        while (tok := self._peek()) is not None and tok[:2] == ("op", op):
            self.i += 1
            args.append(sub())
        return args[0] if len(args) == 1 else Expr(op, tuple(args))

    def expr(self) -> Expr:
        return self._binary("|", self.xor)

    def xor(self) -> Expr:
        return self._binary("^", self.conj)

    def conj(self) -> Expr:
        return self._binary("&", self.unary)

    def unary(self) -> Expr:
        tok = self._peek()
        if tok is not None and tok[:2] == ("op", "!"):
            self.i += 1
            return Expr("!", (self.unary(),))
        return self.atom()

    def atom(self) -> Expr:
        tok = self._peek()
        if tok is None:
            raise ExprSyntaxError(f"{self.text!r} ends where a feature or '(' is expected")
        kind, value, col = tok
        self.i += 1
        if kind == "name":
            return Expr("ref", name=value)
        if value == "(":
            node = self.expr()
            close = self._peek()
            if close is None or close[:2] != ("op", ")"):
                raise ExprSyntaxError(f"missing ')' for the '(' at column {col} of {self.text!r}")
            self.i += 1
            return node
        raise ExprSyntaxError(
            f"unexpected {value!r} at column {col} of {self.text!r}; a feature or '(' is expected"
        )


def evaluate_expr(node: Expr, columns: Mapping[str, np.ndarray]) -> np.ndarray:
    """Evaluate `node` over boolean columns.

    Parameters
    ----------
    node : Expr
    columns : mapping of str to numpy.ndarray, shape=(n_frames,), bool
        A column for every name `node` references.

    Returns
    -------
    numpy.ndarray, shape=(n_frames,), bool

    Raises
    ------
    KeyError
        When a referenced name has no column.
    """
    if node.op == "ref":
        return np.asarray(columns[node.name], dtype=bool)
    values = [evaluate_expr(a, columns) for a in node.args]
    if node.op == "!":
        return ~values[0]
    ufunc = {"&": np.logical_and, "|": np.logical_or, "^": np.logical_xor}[node.op]
    out = values[0].copy()
    for v in values[1:]:
        ufunc(out, v, out=out)
    return out
