"""The SOS-to-SDP layer: polynomial decision variables, SOS constraints, solve.

This module knows nothing of control.  A polynomial whose coefficients are affine
in decision variables is an :class:`AffinePoly` (a constant vector plus one sparse
matrix per decision block).  ``p is SOS`` becomes ONE PSD Gram block ``Q`` on a
Newton-polytope-pruned monomial basis ``m`` and ONE vectorized sparse equality
``A vec(Q) = coef(p)`` (with correlative sparsity, :mod:`safepi_cli.sparsity`: one block ``Q_k`` per term and
ONE equality ``sum_k A_k vec(Q_k) = coef(p)``).  The program is assembled into one sparse conic problem and handed
to Clarabel directly (cvxpy's canonicalization cost ~40 ms per program, more than the solve on
small SOS programs); SCS and MOSEK go through cvxpy, imported lazily.
"""

from __future__ import annotations

import math
import threading
import time
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from .facial import Reduction, reduce_program
from .poly import Poly, combine_terms, graded_order, monomials_of_degree, unique_monomials

if TYPE_CHECKING:
    from .sparsity import Sparsity

#: forced zeros and diagonal facial reduction before every solve (a program may opt out)
REDUCE_BY_DEFAULT = True

#: The normalized solver statuses.
STATUSES = (
    "optimal",
    "optimal_inaccurate",
    "infeasible",
    "infeasible_inaccurate",  # the solver found the program nearly infeasible: not a certificate
    "unbounded",
    "numerical_error",
    "iteration_limit",
    "solver_crash",
)

_CVXPY_STATUS = {
    "optimal": "optimal",
    "optimal_inaccurate": "optimal_inaccurate",
    "infeasible": "infeasible",
    "infeasible_inaccurate": "infeasible_inaccurate",
    "unbounded": "unbounded",
    "unbounded_inaccurate": "unbounded",
    "user_limit": "iteration_limit",
    "solver_error": "numerical_error",
}

SOLVED = ("optimal", "optimal_inaccurate")


def _unique_rows(exps: np.ndarray, nvars: int) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique exponent rows and, for every input row, its index among them."""
    return unique_monomials(np.asarray(exps, dtype=np.int64).reshape(-1, nvars))


@dataclass
class AffinePoly:
    """``p(x) = sum_i (const_i + sum_k lin_k[i, :] @ vec(var_k)) x^exps_i``.

    Attributes
    ----------
    names : tuple of str
        Variable names.
    exps : ndarray, shape (N, n)
        Sorted unique exponents.
    const : ndarray, shape (N,)
        The part that does not depend on decision variables.
    lin : dict of int to scipy.sparse matrix (N x size_k)
        The linear part, per decision block id.
    """

    names: tuple[str, ...]
    exps: np.ndarray
    const: np.ndarray
    lin: dict[int, sp.csr_matrix] = field(default_factory=dict)

    @classmethod
    def from_poly(cls, p: Poly) -> AffinePoly:
        return cls(p.names, p.exps.copy(), p.coefs.astype(float).copy(), {})

    @property
    def nvars(self) -> int:
        return len(self.names)

    def _remap(self, src: np.ndarray, dst_exps: np.ndarray, weights: np.ndarray) -> AffinePoly:
        """Send row ``src[t]`` with weight ``weights[t]`` to monomial ``dst_exps[t]``."""
        uniq, inv = _unique_rows(dst_exps, self.nvars)
        T = sp.csr_matrix((weights, (inv, src)), shape=(uniq.shape[0], self.exps.shape[0]))
        return AffinePoly(self.names, uniq, T @ self.const, {k: (T @ M).tocsr() for k, M in self.lin.items()})

    def __add__(self, other: AffinePoly | Poly | float) -> AffinePoly:
        o = _lift(other, self.names)
        exps = np.vstack([self.exps, o.exps])
        uniq, inv = _unique_rows(exps, self.nvars)
        n1 = self.exps.shape[0]
        T1 = sp.csr_matrix((np.ones(n1), (inv[:n1], np.arange(n1))), shape=(uniq.shape[0], n1))
        n2 = o.exps.shape[0]
        T2 = sp.csr_matrix((np.ones(n2), (inv[n1:], np.arange(n2))), shape=(uniq.shape[0], n2))
        lin: dict[int, sp.csr_matrix] = {}
        for k in set(self.lin) | set(o.lin):
            parts = []
            if k in self.lin:
                parts.append(T1 @ self.lin[k])
            if k in o.lin:
                parts.append(T2 @ o.lin[k])
            lin[k] = sum(parts[1:], parts[0]).tocsr()
        return AffinePoly(self.names, uniq, T1 @ self.const + T2 @ o.const, lin)

    __radd__ = __add__

    def __neg__(self) -> AffinePoly:
        return self * -1.0

    def __sub__(self, other: AffinePoly | Poly | float) -> AffinePoly:
        return self + (-_lift(other, self.names))

    def __rsub__(self, other: AffinePoly | Poly | float) -> AffinePoly:
        return _lift(other, self.names) + (-self)

    def __mul__(self, other: Poly | float) -> AffinePoly:
        if isinstance(other, AffinePoly):
            raise TypeError("the product of two decision polynomials is not affine")
        if not isinstance(other, Poly):
            c = float(other)
            return AffinePoly(self.names, self.exps, self.const * c, {k: M * c for k, M in self.lin.items()})
        q = other.to_float() if other.is_exact else other
        N, K = self.exps.shape[0], q.nterms
        src = np.repeat(np.arange(N), K)
        dst = (self.exps[:, None, :] + q.exps[None, :, :]).reshape(-1, self.nvars)
        w = np.tile(q.coefs, N)
        return self._remap(src, dst, w)

    __rmul__ = __mul__

    def diff(self, j: int) -> AffinePoly:
        mask = self.exps[:, j] > 0
        src = np.nonzero(mask)[0]
        dst = self.exps[mask].copy()
        w = dst[:, j].astype(float)
        dst[:, j] -= 1
        return self._remap(src, dst, w)

    def lie(self, field_: list[Poly]) -> AffinePoly:
        """``dp/dx . field`` for a fixed polynomial vector field."""
        acc = AffinePoly.from_poly(Poly.zero(self.names))
        for j, fj in enumerate(field_):
            if fj.nterms:
                acc = acc + self.diff(j) * fj
        return acc

    def support_mask(self, tol: float = 0.0) -> np.ndarray:
        """Rows that can be nonzero (a nonzero constant or any linear dependence)."""
        mask = np.abs(self.const) > tol
        for M in self.lin.values():
            mask |= np.asarray(abs(M).sum(axis=1)).reshape(-1) > 0
        return mask

    def degree(self) -> int:
        m = self.support_mask()
        return int(self.exps[m].sum(axis=1).max()) if m.any() else -1


def _lift(p: AffinePoly | Poly | float, names: tuple[str, ...]) -> AffinePoly:
    if isinstance(p, AffinePoly):
        return p
    if isinstance(p, Poly):
        return AffinePoly.from_poly(p)
    return AffinePoly.from_poly(Poly.constant(names, float(p)))


# ---------------------------------------------------------------- Gram bases


def _in_hull(points: np.ndarray, target: np.ndarray) -> bool:
    """Is ``target`` a convex combination of the rows of ``points``? (one small LP)"""
    from scipy.optimize import linprog

    k = points.shape[0]
    A_eq = np.vstack([points.T.astype(float), np.ones((1, k))])
    b_eq = np.concatenate([target.astype(float), [1.0]])
    res = linprog(np.zeros(k), A_eq=A_eq, b_eq=b_eq, bounds=(0, None), method="highs")
    return bool(res.status == 0)


def _midpoint_test(support: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """``targets[i]`` is a support point or the midpoint of two (then it is in the hull: no LP needed).

    Rows are encoded as integers in base ``B > 2 * max exponent`` so that the code of a sum of
    two rows is the sum of their codes; ``2 t - s`` is looked up for all targets ``t`` and
    support points ``s`` at once.
    """
    out = np.zeros(targets.shape[0], dtype=bool)
    k, n = support.shape
    if targets.shape[0] == 0 or k == 0 or targets.shape[0] * k > 20_000_000:
        return out
    base = 2 * int(max(support.max(), targets.max())) + 1
    if n * math.log2(base) > 60:
        return out
    weights = base ** np.arange(n, dtype=np.int64)
    codes = np.sort(support @ weights)
    other = 2 * (targets @ weights)[:, None] - codes[None, :]  # the partner each s would need
    pos = np.clip(np.searchsorted(codes, other), 0, k - 1)
    # a partner code is only meaningful when it is non-negative (no borrow across digits)
    return ((codes[pos] == other) & (other >= 0)).any(axis=1)


def newton_basis(support: np.ndarray, nvars: int) -> np.ndarray:
    """Gram basis for a polynomial with the given (possible) support.

    Monomials of degree ``ceil(mindeg/2) .. floor(maxdeg/2)`` whose double lies in the
    Newton polytope of the support, then iteratively without monomials whose diagonal
    Gram entry is forced to zero (``2m`` outside the support and not a sum of two other
    basis monomials) — e.g. the constant when ``p(0) = 0``.
    """
    support = np.asarray(support, dtype=np.int64).reshape(-1, nvars)
    if support.shape[0] == 0:
        return np.zeros((0, nvars), dtype=np.int64)
    degs = support.sum(axis=1)
    cand = monomials_of_degree(nvars, math.ceil(degs.min() / 2), int(degs.max()) // 2)
    lo, hi = support.min(axis=0), support.max(axis=0)
    cand = cand[np.all((2 * cand >= lo) & (2 * cand <= hi), axis=1)]
    supp_set = {tuple(r) for r in support.tolist()}
    mid = _midpoint_test(support, 2 * cand)
    # cheap rejection: w = indicator of the coordinates of 2m; w.2m > max_s w.s separates 2m from N(p)
    ind = (cand > 0).astype(np.int64)
    out = (2 * cand * ind).sum(axis=1) > (support @ ind.T).max(axis=0) if cand.shape[0] else np.zeros(0, bool)
    keep = []
    for row, easy, sep in zip(cand, mid, out, strict=True):
        dbl = tuple((2 * row).tolist())
        keep.append(bool(easy) or (not sep and (dbl in supp_set or _in_hull(support, 2 * row))))
    basis = cand[np.array(keep, dtype=bool)] if cand.shape[0] else cand
    while basis.shape[0]:
        rows = [tuple(r) for r in basis.tolist()]
        sums: dict[tuple[int, ...], int] = {}
        for i in range(len(rows)):
            for j in range(i + 1, len(rows)):
                s = tuple(a + b for a, b in zip(rows[i], rows[j], strict=True))
                sums[s] = sums.get(s, 0) + 1
        drop = [
            i for i, r in enumerate(rows) if tuple(2 * v for v in r) not in supp_set and tuple(2 * v for v in r) not in sums
        ]
        if not drop:
            break
        basis = np.delete(basis, drop, axis=0)
    return basis


def gram_map(basis: np.ndarray) -> tuple[np.ndarray, sp.csr_matrix]:
    """Monomials of ``m' Q m`` and the sparse map ``A`` with ``coef = A @ vec(Q)`` (column-major vec)."""
    k, n = basis.shape
    pairs = (basis[:, None, :] + basis[None, :, :]).transpose(1, 0, 2).reshape(-1, n)  # index i + j*k
    uniq, inv = _unique_rows(pairs, n)
    A = sp.csr_matrix((np.ones(k * k), (inv, np.arange(k * k))), shape=(uniq.shape[0], k * k))
    return uniq, A


# ---------------------------------------------------------------- records


@dataclass
class GramRecord:
    """One SOS condition of a solved program: ``p = m' Q m`` on ``basis``, or ``p = sum_k z_k' Q_k z_k``.

    A multi-term record (correlative sparsity, :mod:`safepi_cli.sparsity`) lists its terms in ``terms``, each a
    GramRecord with its own basis and Gram block; ``basis`` is then their concatenation and ``gram`` the
    block-diagonal matrix of the blocks, so that ``m' Q m`` is still the certified polynomial.
    """

    name: str
    basis: np.ndarray
    gram: np.ndarray
    residual: float = 0.0
    min_eig: float = 0.0
    margin: float = 0.0
    projected_min_eig: float = 0.0  # after the least-norm correction that makes m'Qm = p (floats)
    poly: Poly | None = None  # the certified polynomial p at the solution (floats; informative)
    removed: int = 0  # monomials of the Newton basis the reduction removed (forced zero rows and columns)
    unrepresented: float = 0.0  # largest |coefficient| of p on a monomial no basis pair produces (must be 0)
    terms: list[GramRecord] = field(default_factory=list)  # the SOS terms of a multi-term condition

    @property
    def size(self) -> int:
        return int(self.basis.shape[0])

    def blocks(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(basis, Gram) of every term: the record itself when it has one term."""
        return [(t.basis, t.gram) for t in self.terms] if self.terms else [(self.basis, self.gram)]

    @classmethod
    def of_terms(cls, name: str, terms: list[GramRecord], **kw: Any) -> GramRecord:
        """A multi-term record (one term: that term, renamed)."""
        if len(terms) == 1:
            t = terms[0]
            return cls(name, t.basis, t.gram, **kw)
        basis = np.vstack([t.basis for t in terms])
        return cls(name, basis, _block_diag([t.gram for t in terms]), terms=terms, **kw)


@dataclass
class SOSResult:
    """Outcome of :meth:`SOSProgram.solve`."""

    status: str
    solver: str
    objective: float | None = None
    iterations: int | None = None
    formulate_time: float = 0.0
    compile_time: float = 0.0
    solve_time: float = 0.0
    message: str = ""
    grams: dict[str, GramRecord] = field(default_factory=dict)
    values: dict[int, np.ndarray] = field(default_factory=dict)
    reduction: dict[str, int] = field(default_factory=dict)  # monomials removed per stage (facial.STAGES), rounds
    names: tuple[str, ...] = ()
    faces: list[str] = field(default_factory=list)  # faces the reduction found that are not coordinate faces

    @property
    def ok(self) -> bool:
        return self.status in SOLVED

    def value(self, p: AffinePoly) -> Poly:
        """The polynomial ``p`` at the solution."""
        c = p.const.astype(float).copy()
        for k, M in p.lin.items():
            c = c + M @ self.values[k]
        return Poly(p.names, p.exps, c)

    def scalar(self, p: AffinePoly) -> float:
        v = self.value(p)
        return float(v.coefs[0]) if v.nterms else 0.0


@dataclass
class _SOSConstraint:
    name: str
    poly: AffinePoly
    basis: np.ndarray  # of the first term
    block: int | None  # of the first term
    margin: np.ndarray  # the margin matrix added to the PSD variable (diagonal)
    terms: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (block, basis) of every SOS term


# ---------------------------------------------------------------- linear forms and the program


@dataclass
class LinForm:
    """Rows ``const + sum_k lin_k @ vec(block_k)`` — affine functions of the decision variables.

    The same representation as an :class:`AffinePoly`'s coefficients, without the monomials; the
    program assembles all of them into one sparse conic problem (no modelling layer in between).
    """

    const: np.ndarray
    lin: dict[int, sp.csr_matrix] = field(default_factory=dict)

    __array_ufunc__ = None  # ``ndarray @ LinForm`` and ``float64 * LinForm`` defer to the methods below

    @property
    def rows(self) -> int:
        return int(self.const.shape[0])

    def __getitem__(self, idx: Any) -> LinForm:
        rows = np.arange(self.rows)[idx]
        rows = np.atleast_1d(rows)
        return LinForm(self.const[rows], {k: M[rows] for k, M in self.lin.items()})

    def __rmatmul__(self, W: Any) -> LinForm:
        W = sp.csr_matrix(W) if sp.issparse(W) else sp.csr_matrix(np.atleast_2d(np.asarray(W, dtype=float)))
        return LinForm(W @ self.const, {k: (W @ M).tocsr() for k, M in self.lin.items()})

    def __mul__(self, c: float) -> LinForm:
        return LinForm(self.const * float(c), {k: M * float(c) for k, M in self.lin.items()})

    __rmul__ = __mul__

    def __truediv__(self, c: float) -> LinForm:
        return self * (1.0 / float(c))

    def __neg__(self) -> LinForm:
        return self * -1.0

    def __add__(self, other: LinForm | float | np.ndarray) -> LinForm:
        if not isinstance(other, LinForm):
            c = np.asarray(other, dtype=float)
            if c.ndim and c.shape != self.const.shape:
                raise ValueError(f"cannot add {c.shape[0]} constants to a form of {self.rows} rows")
            return LinForm(self.const + c, dict(self.lin))
        if other.rows != self.rows:
            raise ValueError(f"cannot add forms of {self.rows} and {other.rows} rows")
        lin = dict(self.lin)
        for k, M in other.lin.items():
            lin[k] = (lin[k] + M).tocsr() if k in lin else M
        return LinForm(self.const + other.const, lin)

    __radd__ = __add__

    def __sub__(self, other: LinForm | float | np.ndarray) -> LinForm:
        return self + (-other if isinstance(other, LinForm) else -np.asarray(other, dtype=float))

    @staticmethod
    def stack(forms: list[LinForm]) -> LinForm:
        const = np.concatenate([f.const for f in forms])
        lin: dict[int, sp.csr_matrix] = {}
        for k in {k for f in forms for k in f.lin}:
            ncol = next(f.lin[k].shape[1] for f in forms if k in f.lin)
            parts = [f.lin[k] if k in f.lin else sp.csr_matrix((f.rows, ncol)) for f in forms]
            lin[k] = sp.vstack(parts).tocsr()
        return LinForm(const, lin)


def _tri_index(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Upper-triangle (i <= j) entries in column-major order: Clarabel's PSDTriangleCone layout."""
    cols = np.concatenate([np.full(j + 1, j) for j in range(k)]) if k else np.zeros(0, dtype=int)
    rows = np.concatenate([np.arange(j + 1) for j in range(k)]) if k else np.zeros(0, dtype=int)
    return rows, cols


def _sym_map(k: int, off_diagonal: float) -> sp.csr_matrix:
    """``vec(Q) = T t`` for a symmetric Q from its upper triangle t (column-major), off-diagonals times a factor."""
    r, c = _tri_index(k)
    t = np.arange(r.size)
    off = r != c
    rows = np.concatenate([r + c * k, (c + r * k)[off]])
    cols = np.concatenate([t, t[off]])
    vals = np.where(np.concatenate([off, off[off]]), off_diagonal, 1.0)
    return sp.csr_matrix((vals, (rows, cols)), shape=(k * k, r.size))


def _vec_to_tri(k: int) -> sp.csr_matrix:
    """``vec(Q) = T t`` for a symmetric Q held as its upper triangle t."""
    return _sym_map(k, 1.0)


class SOSProgram:
    """An SOS program: polynomial decision variables, SOS and equality constraints, an objective.

    Everything is kept as sparse linear maps (:class:`AffinePoly`, :class:`LinForm`) and assembled
    at solve time into one conic problem ``min 1/2 x'Px + q'x  s.t.  A x + s = b, s in K`` —
    handed to Clarabel directly, or through cvxpy for SCS and MOSEK.

    Parameters
    ----------
    names : sequence of str
        The indeterminates.
    margin_metric : sequence of float, optional
        State scale ``d`` (see :meth:`margin_diagonal`).
    reduce : bool, optional
        Forced zeros and diagonal facial reduction before solving (:mod:`safepi_cli.facial`); default
        :data:`REDUCE_BY_DEFAULT`. Margins apply to the reduced Gram bases.
    sparsity : Sparsity, optional
        Correlative sparsity (:mod:`safepi_cli.sparsity`): decision polynomials on the cliques' monomials (all
        monomials up to ``dense_degree``), SOS multipliers one term per clique, every SOS constraint one term per
        clique of the chordal graph of its high-degree monomials plus one dense low-degree term. None: one dense
        Gram block per constraint.
    """

    def __init__(self, names: tuple[str, ...] | list[str], margin_metric: tuple[float, ...] | None = None,
                 reduce: bool | None = None, sparsity: Sparsity | None = None) -> None:
        self.names = tuple(names)
        self.sparsity = sparsity
        self._blocks: list[tuple[str, int]] = []  # ("vec", size) or ("psd", k)
        self._sos: list[_SOSConstraint] = []
        self._multipliers: dict[str, list[tuple[int, np.ndarray]]] = {}  # name -> (block, basis) of its terms
        self._eqs: list[LinForm] = []
        self._les: list[LinForm] = []
        self._psd: list[list[list[LinForm]]] = []  # affine symmetric matrices constrained PSD
        self._obj_lin: LinForm | None = None
        self._obj_sq: list[LinForm] = []
        self._t0 = time.perf_counter()
        self._formulate_time: float | None = None
        self._metric = None if margin_metric is None else np.asarray(margin_metric, dtype=float)
        self._margins: dict[int, np.ndarray] = {}  # psd block -> the diagonal margin of Q = S + diag(margin)
        self.reduce = reduce if reduce is not None else REDUCE_BY_DEFAULT
        self._reduction: Reduction | None = None

    # -------------------------------------------------------- variables
    def _block(self, kind: str, size: int) -> int:
        self._blocks.append((kind, size))
        return len(self._blocks) - 1

    def coef(self, p: AffinePoly) -> LinForm:
        """The coefficient vector of ``p`` as a linear form (rows in ``p.exps`` order)."""
        return LinForm(np.asarray(p.const, dtype=float), dict(p.lin))

    def new_poly(self, monomials: np.ndarray, name: str = "", within: tuple[int, ...] | None = None) -> AffinePoly:
        """A polynomial with free coefficients on the given monomials (with sparsity: those on a clique, or on
        the states ``within``)."""
        mons = np.asarray(monomials, dtype=np.int64).reshape(-1, len(self.names))
        if self.sparsity is not None:
            mons = mons[self.sparsity.supported(mons, within)]
        mons = mons[graded_order(mons)]
        k = self._block("vec", mons.shape[0])
        return AffinePoly(self.names, mons, np.zeros(mons.shape[0]), {k: sp.identity(mons.shape[0], format="csr")})

    def new_scalar(self, name: str = "", nonneg: bool = False) -> AffinePoly:
        """A scalar decision variable as a constant polynomial."""
        k = self._block("vec", 1)
        p = AffinePoly(self.names, np.zeros((1, len(self.names)), dtype=np.int64), np.zeros(1),
                       {k: sp.identity(1, format="csr")})
        if nonneg:
            self.add_le(-self.coef(p))
        return p

    def margin_diagonal(self, basis: np.ndarray) -> np.ndarray:
        """Weights w of a margin ``Q >= margin * diag(w)``: 1, or ``prod_j d_j^(2 e_j)`` with a margin metric d.

        With the states scaled as ``x = D z`` the metric ``d`` makes the margin ``margin * |m(x)|^2`` in the
        original coordinates, so scaling changes the conditioning but not the bias a margin introduces.
        """
        if self._metric is None:
            return np.ones(basis.shape[0])
        return np.prod(self._metric[None, :] ** (2 * basis), axis=1)

    def new_sos(self, basis: np.ndarray, name: str, margin: float = 0.0) -> AffinePoly:
        """An SOS polynomial ``m' Q m`` (``Q >= margin * diag(w)``) on the given basis, e.g. an S-procedure multiplier.

        With sparsity: ``sum_k z_k' Q_k z_k``, one term per problem clique on the basis monomials supported on it.
        """
        basis = np.asarray(basis, dtype=np.int64).reshape(-1, len(self.names))
        basis = basis[graded_order(basis)]
        parts = self.sparsity.split(basis) if self.sparsity is not None else [basis]
        parts = parts or [basis]  # nothing on a clique: the dense term (sound, only not sparse)
        out: AffinePoly | None = None
        self._multipliers[name] = []
        for part in parts:
            blk = self._block("psd", part.shape[0])
            mons, A = gram_map(part)
            self._margins[blk] = margin * self.margin_diagonal(part)
            self._multipliers[name].append((blk, part))
            term = AffinePoly(self.names, mons, np.zeros(mons.shape[0]), {blk: A})
            out = term if out is None else out + term
        return out

    # -------------------------------------------------------- constraints
    def add_sos(self, p: AffinePoly | Poly, name: str, margin: float = 0.0) -> np.ndarray:
        """Constrain ``p`` to be SOS, with Gram matrix ``Q >= margin * diag(w)``. Returns the basis.

        One PSD block and ONE sparse equality ``A vec(Q) = coef(p)`` with ``Q = S + margin * diag(w)``, S PSD
        (the margin is applied at assembly, on the reduced basis).
        """
        p = _lift(p, self.names)
        mask = p.support_mask()
        basis = newton_basis(p.exps[mask], len(self.names))
        k = basis.shape[0]
        if k == 0:
            self._eqs.append(self.coef(p))
            self._sos.append(_SOSConstraint(name, p, basis, None, np.zeros((0, 0))))
            return basis
        if self.sparsity is not None:
            parts = _sparse_terms(p.exps[mask], basis, len(self.names), self.sparsity.dense_degree)
            if len(parts) > 1:
                return self._add_sos_terms(p, name, margin, parts)
        mons, A = gram_map(basis)
        # union of the Gram monomials and the support of p: rows of p outside the Gram
        # monomials are forced to zero by rows of zeros in A.
        allm = np.vstack([mons, p.exps])
        uniq, inv = _unique_rows(allm, len(self.names))
        nm = mons.shape[0]
        E1 = sp.csr_matrix((np.ones(nm), (inv[:nm], np.arange(nm))), shape=(uniq.shape[0], nm))
        E2 = sp.csr_matrix((np.ones(p.exps.shape[0]), (inv[nm:], np.arange(p.exps.shape[0]))),
                           shape=(uniq.shape[0], p.exps.shape[0]))
        AQ = (E1 @ A).tocsr()
        blk = self._block("psd", k)
        self._margins[blk] = margin * self.margin_diagonal(basis)
        margin_matrix = np.diag(self._margins[blk])
        eq = LinForm(np.zeros(AQ.shape[0]), {blk: AQ}) - (E2 @ self.coef(p))
        self._eqs.append(eq)
        self._sos.append(_SOSConstraint(name, p, basis, blk, margin_matrix, [(blk, basis)]))
        return basis

    def _add_sos_terms(self, p: AffinePoly, name: str, margin: float, parts: list[np.ndarray]) -> np.ndarray:
        """``p = sum_k z_k' Q_k z_k`` with ``Q_k = S_k + margin * diag(w_k)``, S_k PSD: one equality over all terms."""
        nv = len(self.names)
        maps = [gram_map(part) for part in parts]
        allm = np.vstack([m for m, _ in maps] + [p.exps])
        uniq, inv = _unique_rows(allm, nv)
        lin: dict[int, sp.csr_matrix] = {}
        terms: list[tuple[int, np.ndarray]] = []
        start = 0
        for part, (mons, A) in zip(parts, maps):
            nm = mons.shape[0]
            E = sp.csr_matrix((np.ones(nm), (inv[start:start + nm], np.arange(nm))), shape=(uniq.shape[0], nm))
            start += nm
            blk = self._block("psd", part.shape[0])
            self._margins[blk] = margin * self.margin_diagonal(part)
            lin[blk] = (E @ A).tocsr()
            terms.append((blk, part))
        npx = p.exps.shape[0]
        E2 = sp.csr_matrix((np.ones(npx), (inv[start:], np.arange(npx))), shape=(uniq.shape[0], npx))
        self._eqs.append(LinForm(np.zeros(uniq.shape[0]), lin) - (E2 @ self.coef(p)))
        first_blk, first = terms[0]
        self._sos.append(_SOSConstraint(name, p, first, first_blk, np.diag(self._margins[first_blk]), terms))
        return np.vstack(parts)

    def add_equality(self, p: AffinePoly, name: str = "") -> None:
        """Constrain every coefficient of ``p`` to zero."""
        self._eqs.append(self.coef(p))

    def add_eq(self, form: LinForm) -> None:
        """Every row of ``form`` equals zero."""
        self._eqs.append(form)

    def add_le(self, form: LinForm) -> None:
        """Every row of ``form`` is at most zero."""
        self._les.append(form)

    def add_psd(self, matrix: list[list[LinForm]]) -> None:
        """The symmetric part of a matrix of scalar linear forms is PSD."""
        self._psd.append(matrix)

    def minimize(self, linear: LinForm | None = None, squares: tuple[LinForm, ...] | list[LinForm] = ()) -> None:
        """Minimize ``sum(linear) + sum_i ||squares_i||^2`` (a convex quadratic in the coefficients)."""
        self._obj_lin = linear
        self._obj_sq = list(squares)

    def linear(self, p: AffinePoly, weights: np.ndarray) -> LinForm:
        """``weights @ coef(p)`` (one row)."""
        return np.atleast_2d(np.asarray(weights, dtype=float)) @ self.coef(p)

    # -------------------------------------------------------- assembly
    def psd_sizes(self) -> list[int]:
        """Sizes of every PSD block of the program (Gram terms, multipliers' terms, matrix constraints)."""
        return [k for kind, k in self._blocks if kind == "psd"] + [len(m) for m in self._psd]

    def gram_sizes(self) -> list[int]:
        """Sizes of the Gram blocks of the SOS constraints (every term of a multi-term one)."""
        return [int(b.shape[0]) for c in self._sos for _, b in (c.terms or [(c.block, c.basis)])]

    def _layout(self, reduced: bool = True) -> tuple[list[int], list[sp.csr_matrix], int]:
        """Column offset of each block in x and the map from vec(block) to its columns.

        A PSD block keeps the indices the reduction left (all of them when ``reduced`` is False).
        """
        offsets, maps, n = [], [], 0
        keep = self._reduction.keep if reduced and self._reduction is not None else {}
        for b, (kind, size) in enumerate(self._blocks):
            offsets.append(n)
            if kind == "psd":
                idx = keep.get(b, np.arange(size))
                r = idx.size
                T = _vec_to_tri(r)
                if r < size:  # vec(Q) = P vec(Q[idx, idx]): the removed rows and columns are zero
                    full = (idx[:, None] + size * idx[None, :]).reshape(-1, order="F")
                    P = sp.csr_matrix((np.ones(r * r), (full, np.arange(r * r))), shape=(size * size, r * r))
                    T = (P @ T).tocsr()
                maps.append(T)
                n += T.shape[1]
            else:
                maps.append(sp.identity(size, format="csr"))
                n += size
        return offsets, maps, n

    def _margin_vec(self, b: int) -> np.ndarray | None:
        """vec of the margin matrix of block b on its kept indices (None without a margin)."""
        m = self._margins.get(b)
        if m is None or not np.any(m):
            return None
        size = self._blocks[b][1]
        d = np.zeros(size)
        idx = self._reduction.keep.get(b, np.arange(size)) if self._reduction is not None else np.arange(size)
        d[idx] = m[idx]
        return np.diag(d).reshape(-1, order="F")

    def _shift(self, form: LinForm) -> LinForm:
        """The form with Q = S + margin substituted: a constant shift for every Gram block with a margin."""
        shift = np.zeros(form.rows)
        for k, M in form.lin.items():
            mv = self._margin_vec(k)
            if mv is not None:
                shift = shift + M @ mv
        return LinForm(form.const + shift, form.lin) if np.any(shift) else form

    def _matrix(self, form: LinForm, layout: tuple[list[int], list[sp.csr_matrix], int]) -> sp.csr_matrix:
        offsets, maps, n = layout
        if not form.lin:
            return sp.csr_matrix((form.rows, n))
        rows, cols, vals = [], [], []
        for k, M in form.lin.items():
            B = (M @ maps[k]).tocoo()
            rows.append(B.row)
            cols.append(B.col + offsets[k])
            vals.append(B.data)
        return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(form.rows, n))

    def _conic(self) -> dict[str, Any]:
        """``A x + s = b``: zero cone (equalities), nonnegative cone (inequalities), PSD triangle cones."""
        layout = self._layout()
        offsets, maps, n = layout
        A_rows: list[sp.csr_matrix] = []
        b_rows: list[np.ndarray] = []
        cones: list[tuple[str, int]] = []
        for kind, forms in (("zero", self._eqs), ("nonneg", self._les)):
            forms = [f for f in forms if f.rows]
            if forms:
                F = self._shift(LinForm.stack(forms))
                A_rows.append(self._matrix(F, layout))
                b_rows.append(-F.const)
                cones.append((kind, F.rows))
        for blk, (kind, _k) in enumerate(self._blocks):
            k = int(round(math.sqrt(maps[blk].shape[1] * 2 + 0.25) - 0.5)) if kind == "psd" else 0
            if kind != "psd" or k == 0:
                continue
            r, c = _tri_index(k)
            scale = np.where(r == c, 1.0, math.sqrt(2.0))
            t = np.arange(r.size)
            A_rows.append(sp.csr_matrix((-scale, (t, offsets[blk] + t)), shape=(r.size, n)))
            b_rows.append(np.zeros(r.size))
            cones.append(("psd", k))
        for mat in self._psd:
            k = len(mat)
            r, c = _tri_index(k)
            scale = np.where(r == c, 1.0, math.sqrt(2.0))
            entries = self._shift(LinForm.stack([(mat[i][j] + mat[j][i]) * (0.5 * s) for i, j, s in zip(r, c, scale)]))
            A_rows.append(-self._matrix(entries, layout))
            b_rows.append(entries.const)
            cones.append(("psd", k))
        A = sp.vstack(A_rows).tocsc() if A_rows else sp.csc_matrix((0, n))
        b = np.concatenate(b_rows) if b_rows else np.zeros(0)
        q = np.zeros(n)
        const = 0.0
        if self._obj_lin is not None:
            total = self._shift(np.ones((1, self._obj_lin.rows)) @ self._obj_lin)
            q += np.asarray(self._matrix(total, layout).todense()).reshape(-1)
            const += float(total.const[0])
        G_parts, g_parts = [], []
        for form in map(self._shift, self._obj_sq):
            G_parts.append(self._matrix(form, layout))
            g_parts.append(form.const)
        if G_parts:
            G = sp.vstack(G_parts).tocsr()
            g = np.concatenate(g_parts)
            P = (2.0 * (G.T @ G)).tocsc()
            q += 2.0 * (G.T @ g)
            const += float(g @ g)
        else:
            G, g, P = None, None, sp.csc_matrix((n, n))
        return {"A": A, "b": b, "cones": cones, "q": q, "P": P, "G": G, "g": g, "const": const, "n": n,
                "layout": layout}

    # -------------------------------------------------------- solve
    def solve(self, solver: str = "clarabel", settings: dict[str, Any] | None = None) -> SOSResult:
        """Solve; never raises for solver failures: the status says what happened."""
        if self._formulate_time is None:  # a re-solve (e.g. a fallback solver) does not formulate again
            self._formulate_time = time.perf_counter() - self._t0
        res = SOSResult(status="solver_crash", solver=solver.lower(), formulate_time=self._formulate_time,
                        names=self.names)
        t1 = time.perf_counter()
        self._reduce()
        red = self._reduction
        if red is not None:
            res.reduction = {**red.removed, "rounds": red.rounds, "fixed": sum(len(v) for v in red.fixed.values())}
            res.faces = [self._face_text(b, idx, v) for b, idx, v in red.faces]
            if red.infeasible:
                res.status, res.message = "infeasible", f"by the facial reduction (its LP certificate, in floating point): {red.infeasible}"
                res.compile_time = time.perf_counter() - t1
                return res
        data = self._conic()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "solution may be inaccurate": the status says so
                if solver.lower() == "clarabel":
                    status, x, iters, solve_time = _clarabel_solve(data, settings or {})
                else:
                    status, x, iters, solve_time = _cvxpy_solve(data, solver, settings or {})
        except (KeyboardInterrupt, SystemExit):
            raise
        except BaseException as exc:  # noqa: BLE001 - pyo3 PanicException is a BaseException
            if "KeyboardInterrupt" in str(exc):  # Ctrl-C inside a Rust callback comes back as a panic
                raise KeyboardInterrupt from None
            res.status, res.message = _exception_status(exc), f"{type(exc).__name__}: {exc}"
            res.compile_time = time.perf_counter() - t1
            return res
        res.status, res.iterations, res.solve_time = status, iters, solve_time
        res.compile_time = max(time.perf_counter() - t1 - solve_time, 0.0)
        if not res.ok:
            return res
        if x is None or not np.all(np.isfinite(x)):
            res.status, res.message = "numerical_error", "solver returned no primal values"
            return res
        offsets, maps, _ = data["layout"]
        for k in range(len(self._blocks)):
            xk = x[offsets[k]: offsets[k] + maps[k].shape[1]]
            res.values[k] = maps[k] @ xk
            mv = self._margin_vec(k)
            if mv is not None:
                res.values[k] = res.values[k] + mv
        if red is not None:  # coefficients the rows force take their forced value exactly (zeros stay zeros)
            for k, fixed in red.fixed.items():
                for i, v in fixed.items():
                    res.values[k][i] = v
            red.snap(res.values)  # the equations the face implies hold exactly
        res.objective = float(data["q"] @ x + 0.5 * x @ (data["P"] @ x)) + data["const"]
        for c in self._sos:
            if c.block is None:
                res.grams[c.name] = GramRecord(c.name, c.basis, np.zeros((0, 0)), _max_abs(res.value(c.poly).coefs))
                continue
            if len(c.terms) > 1:
                res.grams[c.name] = self._gram_terms(c.name, c.terms, res, res.value(c.poly))
                continue
            res.grams[c.name] = self._gram(c.name, c.block, c.basis, res, res.value(c.poly))
        for mname, terms in self._multipliers.items():
            if len(terms) > 1:
                res.grams[mname] = self._gram_terms(mname, terms, res, None)
            else:
                blk, basis = terms[0]
                res.grams[mname] = self._gram(mname, blk, basis, res, None)
        return res

    def _reduce(self) -> None:
        """Forced zeros and diagonal facial reduction (once per program; re-solves reuse it)."""
        if self._reduction is not None or not self.reduce:
            return
        layout = self._layout(reduced=False)
        offsets, _, n = layout

        def rows(forms: list[LinForm]) -> tuple[sp.csr_matrix, np.ndarray]:
            forms = [f for f in forms if f.rows]
            if not forms:
                return sp.csr_matrix((0, n)), np.zeros(0)
            F = LinForm.stack(forms)
            return self._matrix(F, layout), F.const

        E, c = rows(self._eqs)
        L, cl = rows(self._les)
        self._reduction = reduce_program(self._blocks, offsets, n, E, c, L, cl)

    def _face_text(self, blk: int, idx: np.ndarray, v: np.ndarray) -> str:
        """The text of a face the reduction found that is not a coordinate face (``v``: a kernel vector of D)."""
        name, basis = next(((c.name, b) for c in self._sos for k, b in c.terms if k == blk), (None, None))
        if name is None:
            name, basis = next(((n, b) for n, terms in self._multipliers.items() for k, b in terms if k == blk),
                               (f"block {blk}", None))
        v = v / v[np.argmax(np.abs(v))]
        terms = []
        for c, i in zip(v, idx):
            if abs(c) > 1e-6:
                mono = "*".join(f"{n}^{e}" if e > 1 else n for n, e in zip(self.names, basis[i]) if e) if basis is not None \
                    else f"m{i}"
                terms.append(f"{c:.3g}*{mono or '1'}")
        return f"{name}: on every feasible point its Gram matrix is confined to the kernel of a diagonally dominant " \
               f"dual, which contains {' + '.join(terms).replace('+ -', '- ')}: a face that is not a coordinate face " \
               "(a monomial Gram basis cannot express it)"

    def _gram(self, name: str, blk: int, basis: np.ndarray, res: SOSResult, p: Poly | None) -> GramRecord:
        """The Gram record of a block on its kept basis (the removed monomials have zero rows and columns)."""
        k = basis.shape[0]
        Q = res.values[blk].reshape(k, k, order="F")
        Q = 0.5 * (Q + Q.T)
        idx = self._reduction.keep.get(blk, np.arange(k)) if self._reduction is not None else np.arange(k)
        margins = self._margins.get(blk, np.zeros(k))[idx]
        rec = _gram_record(name, basis[idx], Q[np.ix_(idx, idx)], p, float(margins.min()) if idx.size else 0.0)
        rec.removed = k - idx.size
        return rec

    def _gram_terms(self, name: str, terms: list[tuple[int, np.ndarray]], res: SOSResult, p: Poly | None) -> GramRecord:
        """The record of a multi-term condition: each term on its kept basis, checked against p together."""
        parts = [self._gram(f"{name}[{k}]", blk, basis, res, None) for k, (blk, basis) in enumerate(terms)]
        parts = [t for t in parts if t.size] or parts[:1]
        margin = min(t.margin for t in parts)
        rec = _gram_record_terms(name, parts, p, margin)
        rec.removed = sum(t.removed for t in parts)
        return rec


_CLARABEL_STATUS = {
    "Solved": "optimal",
    "AlmostSolved": "optimal_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded",
    "MaxIterations": "iteration_limit",
    "MaxTime": "iteration_limit",
    "NumericalError": "numerical_error",
    "InsufficientProgress": "numerical_error",
}


def _exception_status(exc: BaseException) -> str:
    try:
        import cvxpy as cp

        if isinstance(exc, cp.error.SolverError):
            return "numerical_error"
    except ImportError:  # pragma: no cover
        pass
    return "solver_crash"


def _interruptible(fn: Any) -> Any:
    """Call a solver that releases the GIL in a worker thread, so that Ctrl-C reaches the main thread at once.

    (A Python signal handler only runs between bytecodes: during a minute-long Rust solve it would wait for
    the solve to end.) On KeyboardInterrupt the worker is abandoned; it dies with the process.
    """
    if threading.current_thread() is not threading.main_thread():
        return fn()
    box: dict[str, Any] = {}

    def work() -> None:
        try:
            box["out"] = fn()
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
            box["exc"] = exc

    th = threading.Thread(target=work, name="safepi-solver", daemon=True)
    th.start()
    while th.is_alive():
        th.join(0.05)
    if "exc" in box:
        raise box["exc"]
    return box["out"]


def _clarabel_solve(data: dict[str, Any], settings: dict[str, Any]) -> tuple[str, np.ndarray | None, int, float]:
    """Clarabel on the assembled conic data (its default direct solver choice is kept)."""
    import clarabel

    cones = []
    for kind, size in data["cones"]:
        cones.append({"zero": clarabel.ZeroConeT, "nonneg": clarabel.NonnegativeConeT,
                      "psd": clarabel.PSDTriangleConeT}[kind](size))
    s = clarabel.DefaultSettings()
    s.verbose = False
    for key, val in settings.items():
        setattr(s, key, val)
    P = sp.triu(data["P"]).tocsc()
    solver = clarabel.DefaultSolver(P, data["q"], data["A"], data["b"], cones, s)
    sol = _interruptible(solver.solve)
    status = _CLARABEL_STATUS.get(str(sol.status), "numerical_error")
    x = np.asarray(sol.x, dtype=float) if sol.x is not None else None
    return status, x, int(sol.iterations), float(sol.solve_time)


def _cvxpy_solve(data: dict[str, Any], solver: str, settings: dict[str, Any]) -> tuple[str, np.ndarray | None, int | None, float]:
    """SCS / MOSEK (or anything cvxpy knows) on the same conic data."""
    import cvxpy as cp

    n = data["n"]
    x = cp.Variable(n)
    A, b = data["A"].tocsr(), data["b"]
    cons = []
    row = 0
    for kind, size in data["cones"]:
        if kind == "zero":
            cons.append(A[row: row + size] @ x == b[row: row + size])
            row += size
        elif kind == "nonneg":
            cons.append(A[row: row + size] @ x <= b[row: row + size])
            row += size
        else:
            r, c = _tri_index(size)
            m = r.size
            svec = b[row: row + m] - A[row: row + m] @ x
            M = cp.reshape(_sym_map(size, 1.0 / math.sqrt(2.0)) @ svec, (size, size), order="F")
            cons.append(0.5 * (M + M.T) >> 0)
            row += m
    obj = data["q"] @ x
    if data["G"] is not None:
        obj = obj + cp.sum_squares(data["G"] @ x + data["g"]) - 2.0 * (data["G"].T @ data["g"]) @ x
    prob = cp.Problem(cp.Minimize(obj), cons)
    prob.solve(solver=solver.upper(), **settings)
    status = _CVXPY_STATUS.get(str(prob.status), "numerical_error")
    stats = prob.solver_stats
    xv = None if x.value is None else np.asarray(x.value, dtype=float)
    return status, xv, getattr(stats, "num_iters", None), float(getattr(stats, "solve_time", 0.0) or 0.0)


def _block_diag(blocks: list[np.ndarray]) -> np.ndarray:
    k = sum(b.shape[0] for b in blocks)
    out = np.zeros((k, k), dtype=blocks[0].dtype if blocks else float)
    i = 0
    for b in blocks:
        out[i:i + b.shape[0], i:i + b.shape[0]] = b
        i += b.shape[0]
    return out


def _sparse_terms(support: np.ndarray, basis: np.ndarray, nvars: int, dense_degree: int = -1) -> list[np.ndarray]:
    """The bases of a correlatively sparse decomposition of a polynomial with this support and Newton basis.

    The cliques are those of a chordal extension of the sparsity graph of the support's monomials of degree above
    ``2 dense_degree``; the basis monomials of degree at most ``dense_degree`` form one more (dense) term, which
    represents every low-degree monomial whatever its states (:mod:`safepi_cli.sparsity`). A monomial whose double
    no single term can produce any more (not in the support, and no sum of two other monomials of one term) is
    forced to zero in every term and is dropped, as :func:`newton_basis` does for one term.
    """
    from .sparsity import chordal_cliques, split_basis, support_adjacency

    support = np.asarray(support).reshape(-1, nvars)
    high = support[support.sum(axis=1) > 2 * dense_degree]
    if high.shape[0] == 0:
        return [basis]
    parts = split_basis(basis, chordal_cliques(support_adjacency(high, nvars)), dense_degree)
    if len(parts) <= 1:
        return parts
    supp = {tuple(r) for r in np.asarray(support).tolist()}
    while True:
        sums: set[tuple[int, ...]] = set()
        for part in parts:
            rows = part.tolist()
            for i in range(len(rows)):
                for j in range(i + 1, len(rows)):
                    sums.add(tuple(a + b for a, b in zip(rows[i], rows[j])))
        keep = [np.array([tuple(2 * v for v in r) in supp or tuple(2 * v for v in r) in sums for r in part.tolist()],
                         dtype=bool) for part in parts]
        if all(k.all() for k in keep):
            break
        parts = [part[k] for part, k in zip(parts, keep) if k.any()]
    return parts


def _max_abs(x: np.ndarray) -> float:
    return float(np.max(np.abs(x))) if x.size else 0.0


def _gram_record(name: str, basis: np.ndarray, Q: np.ndarray, p: Poly | None, margin: float = 0.0) -> GramRecord:
    min_eig = float(np.linalg.eigvalsh(Q).min()) if Q.size else 0.0
    resid, proj, unrep = 0.0, min_eig, 0.0
    if p is not None and Q.size:
        resid = _max_abs((gram_poly(basis, Q, p.names) - p).coefs)
        proj = float(np.linalg.eigvalsh(project_gram_float(basis, Q, p)).min())
        mons, _ = gram_map(basis)
        produced = {tuple(r) for r in mons.tolist()}
        out = [abs(float(c)) for e, c in zip(p.exps.tolist(), p.coefs.tolist()) if tuple(e) not in produced]
        unrep = max(out, default=0.0)
    elif p is not None:
        unrep = _max_abs(p.coefs)
    return GramRecord(name, basis, Q, resid, min_eig, margin, proj, p, unrepresented=unrep)


def _gram_record_terms(name: str, parts: list[GramRecord], p: Poly | None, margin: float) -> GramRecord:
    """The record of ``p = sum_k z_k' Q_k z_k``: residual, smallest eigenvalues (plain and after the joint
    least-norm projection onto the identity) and the largest coefficient of p no term produces."""
    min_eig = min(t.min_eig for t in parts)
    resid, proj, unrep = 0.0, min_eig, 0.0
    if p is not None:
        total = Poly.zero(p.names)
        for t in parts:
            if t.size:
                total = total + gram_poly(t.basis, t.gram, p.names)
        resid = _max_abs((total - p).coefs)
        projected = project_grams_float([t.basis for t in parts], [t.gram for t in parts], p)
        proj = min(float(np.linalg.eigvalsh(Q).min()) for Q in projected if Q.size)
        produced = {tuple(r) for t in parts for r in gram_map(t.basis)[0].tolist()}
        unrep = max((abs(float(c)) for e, c in zip(p.exps.tolist(), p.coefs.tolist()) if tuple(e) not in produced),
                    default=0.0)
    terms = [GramRecord(t.name, t.basis, t.gram, 0.0, t.min_eig, t.margin, t.min_eig) for t in parts]
    return GramRecord.of_terms(name, terms, residual=resid, min_eig=min_eig, margin=margin, projected_min_eig=proj,
                               poly=p, unrepresented=unrep)


def project_grams_float(bases: list[np.ndarray], Qs: list[np.ndarray], p: Poly) -> list[np.ndarray]:
    """The joint least-norm correction of the Gram blocks of ``p = sum_k z_k' Q_k z_k`` (floats).

    The stacked coefficient map ``[A_1 ... A_K]`` is still diagonal over monomial pairs (of all terms): each
    residual is spread equally over every pair, in every term, that produces its monomial.
    """
    maps = [gram_map(b) for b in bases]
    allm = np.vstack([m for m, _ in maps])
    uniq, inv = _unique_rows(allm, allm.shape[1])
    target = np.zeros(uniq.shape[0])
    pos = {tuple(r): i for i, r in enumerate(uniq.tolist())}
    for e, c in zip(p.exps.tolist(), p.coefs.tolist()):
        i = pos.get(tuple(e))
        if i is not None:
            target[i] = float(c)
    lifted, start = [], 0
    for mons, A in maps:
        nm = mons.shape[0]
        E = sp.csr_matrix((np.ones(nm), (inv[start:start + nm], np.arange(nm))), shape=(uniq.shape[0], nm))
        lifted.append((E @ A).tocsr())
        start += nm
    vecs = [Q.reshape(-1, order="F") for Q in Qs]
    produced = sum((A @ v for A, v in zip(lifted, vecs)), np.zeros(uniq.shape[0]))
    counts = sum((np.asarray(A.sum(axis=1)).reshape(-1) for A in lifted), np.zeros(uniq.shape[0]))
    r = (target - produced) / np.maximum(counts, 1.0)
    out = []
    for A, v, b in zip(lifted, vecs, bases):
        k = b.shape[0]
        M = (v + A.T @ r).reshape(k, k, order="F")
        out.append(0.5 * (M + M.T))
    return out


def project_gram_float(basis: np.ndarray, Q: np.ndarray, p: Poly) -> np.ndarray:
    """The least-norm correction of Q with ``m' Q m = p`` on the Gram monomials (what the verifier does exactly).

    The coefficient map is diagonal over monomial pairs: each residual is spread equally over its pairs.
    Monomials of p that no pair produces are left out (the exact verifier rejects them).
    """
    k = basis.shape[0]
    mons, A = gram_map(basis)
    target = np.zeros(mons.shape[0])
    pos = {tuple(r): i for i, r in enumerate(mons.tolist())}
    for e, c in zip(p.exps.tolist(), p.coefs.tolist()):
        i = pos.get(tuple(e))
        if i is not None:
            target[i] = float(c)
    vecQ = Q.reshape(-1, order="F")
    counts = np.asarray(A.sum(axis=1)).reshape(-1)
    corr = A.T @ ((target - A @ vecQ) / counts)
    out = (vecQ + corr).reshape(k, k, order="F")
    return 0.5 * (out + out.T)


def gram_poly(basis: np.ndarray, Q: np.ndarray, names: tuple[str, ...]) -> Poly:
    """The polynomial ``m' Q m`` (float or exact, following the dtype of ``Q``)."""
    k, n = basis.shape
    pairs = (basis[:, None, :] + basis[None, :, :]).reshape(-1, n)
    coefs = np.asarray(Q).reshape(-1)
    e, c = combine_terms(pairs, coefs.astype(object) if coefs.dtype == object else coefs.astype(float), n)
    return Poly(names, e, c, canonical=True)
