"""Nested Horner form of a polynomial, rendered as source text of a language (or evaluated on any numbers).

``p(x) = c_0(x_1..) + x_0 (c_1(x_1..) + x_0 (c_2(x_1..) + ...))``, variable by variable; every coefficient is
written with ``repr`` (the shortest text that reads back to the same binary64 number).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .poly import Poly


@dataclass(frozen=True)
class HornerNode:
    """``x_var^shift * (c_0 + x_var (c_1 + x_var (c_2 + ...)))``; a child is a HornerNode or a float."""

    var: int
    shift: int
    children: tuple[Any, ...]


def horner(p: Poly) -> Any:
    """The nested Horner form of p (variable 0 outermost): a float or a :class:`HornerNode` tree."""
    exps = np.asarray(p.exps, dtype=np.int64).reshape(-1, p.nvars)
    coefs = np.asarray([float(c) for c in p.coefs], dtype=float)
    keep = coefs != 0
    return _horner(exps[keep], coefs[keep], 0, p.nvars)


def _horner(exps: np.ndarray, coefs: np.ndarray, var: int, n: int) -> Any:
    if exps.shape[0] == 0:
        return 0.0
    if var == n:
        return float(coefs.sum())  # one term: monomials are distinct
    degs = exps[:, var]
    lo, hi = int(degs.min()), int(degs.max())
    if lo == hi == 0:
        return _horner(exps, coefs, var + 1, n)
    kids = tuple(_horner(exps[degs == k], coefs[degs == k], var + 1, n) for k in range(lo, hi + 1))
    return HornerNode(var, lo, kids)


def evaluate_horner(node: Any, xs: Sequence[Any]) -> Any:
    """Evaluate a Horner tree with ``+`` and ``*`` on ``xs[i]`` (floats, numpy arrays or CasADi symbols)."""
    if not isinstance(node, HornerNode):
        return node
    x = xs[node.var]
    acc = evaluate_horner(node.children[-1], xs)
    for c in reversed(node.children[:-1]):
        acc = acc * x
        if not (isinstance(c, float) and c == 0.0):
            acc = evaluate_horner(c, xs) + acc
    for _ in range(node.shift):
        acc = acc * x
    return acc


@dataclass(frozen=True)
class Lang:
    """How a language writes ``x_i``, a product and a literal."""

    var: Callable[[int], str]
    mul: str = "*"
    nan: str = "NAN"

    def lit(self, c: float) -> str:
        if np.isnan(c):
            return self.nan
        s = repr(float(c))
        return f"({s})" if s.startswith("-") else s


def render(node: Any, lang: Lang) -> str:
    """A Horner tree as source text."""
    if not isinstance(node, HornerNode):
        return lang.lit(node)
    x = lang.var(node.var)
    acc = render(node.children[-1], lang)
    for c in reversed(node.children[:-1]):
        acc = f"{x}{lang.mul}{_paren(acc)}"
        if not (isinstance(c, float) and c == 0.0):
            acc = f"{render(c, lang)} + {acc}"
    for _ in range(node.shift):
        acc = f"{x}{lang.mul}{_paren(acc)}"
    return acc


def _paren(s: str) -> str:
    """Parenthesize s unless it is one token (a variable or an unsigned literal)."""
    return s if re.fullmatch(r"[A-Za-z0-9_.\[\]]+|\(-[0-9.e+-]+\)", s) else f"({s})"
