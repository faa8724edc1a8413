"""A safe parser from expression text to :class:`~safepi_cli.poly.Poly` (built on :mod:`ast`).

Only numbers, declared symbols, ``+ - * / **`` (non-negative integer powers, division by
constants) and parentheses are accepted.  Nothing is ever evaluated by Python.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Sequence

import numpy as np

from .errors import ParseError
from .poly import Poly

MAX_POWER = 32
MAX_LENGTH = 20_000
#: Largest expansion (number of monomials) a power may produce, and largest number of
#: term pairs a product may form: bounds the memory a short text can make us allocate.
MAX_TERMS = 50_000
MAX_PAIRS = 2_000_000
#: Largest number of syntax-tree nodes an expression may have (the builder works without recursion).
MAX_NODES = 20_000


def _parse_tree(src: str, where: str) -> ast.Expression:
    """``ast.parse`` in eval mode; deep nesting and other parser failures are :class:`ParseError`."""
    try:
        tree = ast.parse(src, mode="eval")
    except SyntaxError as exc:
        raise ParseError(f"{where}: cannot parse {src!r}: {exc.msg}") from None
    except (RecursionError, MemoryError, ValueError):
        raise ParseError(f"{where}: expression nested too deeply to parse") from None
    count = 0
    for _ in ast.walk(tree):  # breadth-first with a queue: no recursion
        count += 1
        if count > MAX_NODES:
            raise ParseError(f"{where}: expression has more than {MAX_NODES} syntax nodes")
    return tree


def parse_poly(text: object, names: Sequence[str], where: str = "expression") -> Poly:
    """Parse ``text`` into a polynomial over ``names``.

    Parameters
    ----------
    text : str or number
        The expression, e.g. ``"-x1 + x2 + x1**2*x2 + 0.6*u1"``.
    names : sequence of str
        The symbols that may appear.
    where : str
        Where the text came from (file and field), used in error messages.

    Raises
    ------
    ParseError
        With a message quoting the offending part of the text.
    """
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise ParseError(f"{where}: expected an expression (text or number), got {type(text).__name__}")
    if isinstance(text, (int, float)):
        if isinstance(text, int) and abs(text) > 2**1023:
            raise ParseError(f"{where}: the number {text!r} is too large")
        if not math.isfinite(text):
            raise ParseError(f"{where}: the number {text!r} is not finite")
        return Poly.constant(names, float(text))
    src = text.strip()
    if not src:
        raise ParseError(f"{where}: empty expression")
    if len(src) > MAX_LENGTH:
        raise ParseError(f"{where}: expression longer than {MAX_LENGTH} characters")
    tree = _parse_tree(src, where)
    return _Builder(src, tuple(names), where).build(tree.body)


def parse_inequality(text: object, names: Sequence[str], where: str) -> Poly:
    """Parse ``lhs <= rhs`` (or ``<``, ``>=``, ``>``) into ``p`` with the set being ``{p >= 0}``."""
    if not isinstance(text, str):
        raise ParseError(f"{where}: expected an inequality such as 'x1**2 + x2**2 <= 1', got {text!r}")
    if len(text) > MAX_LENGTH:
        raise ParseError(f"{where}: inequality longer than {MAX_LENGTH} characters")
    tree = _parse_tree(text.strip(), where)
    node = tree.body
    if not isinstance(node, ast.Compare) or len(node.ops) != 1:
        raise ParseError(f"{where}: {text!r} is not a single inequality (use <=, <, >= or >)")
    b = _Builder(text.strip(), tuple(names), where)
    lhs, rhs = b.build(node.left), b.build(node.comparators[0])
    op = node.ops[0]
    if isinstance(op, (ast.LtE, ast.Lt)):
        return rhs - lhs
    if isinstance(op, (ast.GtE, ast.Gt)):
        return lhs - rhs
    raise ParseError(f"{where}: {text!r}: only <=, <, >= and > are allowed")


class _Builder:
    def __init__(self, src: str, names: tuple[str, ...], where: str) -> None:
        self.src, self.names, self.where = src, names, where

    def fail(self, node: ast.AST, why: str) -> ParseError:
        seg = ast.get_source_segment(self.src, node) or self.src
        return ParseError(f"{self.where}: {why} in {seg!r}")

    def build(self, root: ast.AST) -> Poly:
        """The polynomial of a syntax tree, built bottom-up with an explicit stack (no recursion)."""
        done: dict[int, Poly] = {}
        stack: list[tuple[ast.AST, bool]] = [(root, False)]
        while stack:
            node, expanded = stack.pop()
            kids = self._children(node)
            if not expanded and kids:
                stack.append((node, True))
                stack.extend((k, False) for k in kids)
                continue
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                val = self._combine(node, [done.pop(id(k)) for k in kids])
            if not np.all(np.isfinite(val.coefs.astype(float))):
                raise self.fail(node, "a coefficient overflows a float")
            done[id(node)] = val
        return done[id(root)]

    def _children(self, node: ast.AST) -> list[ast.AST]:
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            return [node.operand]
        if isinstance(node, ast.BinOp):
            return [node.left] if isinstance(node.op, ast.Pow) else [node.left, node.right]
        return []

    def _combine(self, node: ast.AST, args: list[Poly]) -> Poly:
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise self.fail(node, "only numbers are allowed as constants")
            if isinstance(v, int) and abs(v) > 2**1023:
                raise self.fail(node, "number too large")
            if not math.isfinite(float(v)):
                raise self.fail(node, "non-finite number")
            return Poly.constant(self.names, float(v))
        if isinstance(node, ast.Name):
            if node.id not in self.names:
                allowed = ", ".join(self.names) or "none"
                raise self.fail(node, f"unknown symbol {node.id!r} (declared: {allowed})")
            return Poly.variable(self.names, node.id)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            return -args[0] if isinstance(node.op, ast.USub) else args[0]
        if isinstance(node, ast.BinOp):
            if isinstance(node.op, ast.Pow):
                base = args[0]
                k = self._exponent(node.right, node)
                if base.degree() * k > 4 * MAX_POWER:
                    raise self.fail(node, "resulting degree too large")
                nv = int((base.exps.sum(axis=0) > 0).sum()) if base.nterms else 0
                if k > 1 and math.comb(nv + base.degree() * k, nv) > MAX_TERMS:
                    raise self.fail(node, "expansion too large")
                return base**k
            left, right = args
            if isinstance(node.op, ast.Mult) and (
                left.nterms * right.nterms > MAX_PAIRS or left.degree() + right.degree() > 4 * MAX_POWER
            ):
                raise self.fail(node, "product too large")
            if isinstance(node.op, ast.Add):
                return left + right
            if isinstance(node.op, ast.Sub):
                return left - right
            if isinstance(node.op, ast.Mult):
                return left * right
            if isinstance(node.op, ast.Div):
                if right.degree() > 0:
                    raise self.fail(node, "division by a non-constant expression")
                c = float(right.coefficient([0] * len(self.names)))
                if c == 0:
                    raise self.fail(node, "division by zero")
                return left / c
            raise self.fail(node, f"operator {type(node.op).__name__} is not allowed")
        if isinstance(node, ast.Call):
            raise self.fail(node, "function calls are not allowed")
        if isinstance(node, ast.Attribute):
            raise self.fail(node, "attribute access is not allowed")
        raise self.fail(node, f"{type(node).__name__} is not allowed")

    def _exponent(self, node: ast.AST, power: ast.AST) -> int:
        # errors quote the whole power (``x1**1000``), not just the exponent
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            raise self.fail(power, "negative exponents are not allowed")
        if not isinstance(node, ast.Constant) or isinstance(node.value, bool):
            raise self.fail(power, "exponents must be non-negative integer literals")
        v = node.value
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        if not isinstance(v, int) or v < 0:
            raise self.fail(power, "exponents must be non-negative integers")
        if v > MAX_POWER:
            raise self.fail(power, f"exponent {v} exceeds the limit {MAX_POWER}")
        return v
