"""Figures of a result (PNG, matplotlib's Agg backend), one function per figure.

Every function takes the parsed result file (and its ``simulation`` section) and writes one PNG; nothing
here solves anything.  matplotlib is imported inside the functions, so importing this module is cheap.

``safe_set.png``
    unsafe sets, the safe sets of the initial and of the final policy, the domain, level sets of V and
    closed-loop trajectories (a 2-D slice for n > 2, an interval diagram for n = 1);
``states.png``
    each state over time for every controller, from one or two initial states; with input bounds also each
    bounded input (as the law asks for it, before saturation) with its bounds, crosses where a CBF-QP filter
    was infeasible;
``convergence.png``
    per iteration: int_Omega V, delta, the intervention and the safe-set size;
``cost.png``
    J / J_opt per controller and initial state (the nominal controllers raw and behind the CBF-QP filter,
    the safe policy), titled with the median J_safe / J_filtered_LQR.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
from .poly import Poly
from .simulate import LABELS, ResultModel, model_from_result

FIGURES = ("safe_set.png", "states.png", "convergence.png", "cost.png")
STYLE = {  # controller -> (colour, line style)
    "initial": ("0.72", "-"),
    "cbf_qp": ("0.45", "--"),
    "safe": ("tab:blue", "-"),
    "optimal": ("black", (0, (1, 2))),
    "autonomous": ("tab:blue", "-"),
    "lqr": ("tab:red", ":"),
    "lqr_cbf": ("tab:orange", "-"),
    "lqr_cbf0": ("goldenrod", "-."),
    "pi": ("tab:olive", ":"),
    "pi_cbf": ("tab:olive", "-"),
    "pi_cbf0": ("tab:olive", "-."),
    "nominal": ("tab:purple", ":"),
    "nominal_cbf": ("tab:purple", "-"),
    "nominal_cbf0": ("tab:purple", "-."),
}
#: the controllers drawn in states.png and cost.png (the others are in the table and the result file)
SHOWN = ("initial", "lqr", "lqr_cbf", "lqr_cbf0", "pi", "pi_cbf", "nominal", "nominal_cbf", "safe", "optimal",
         "autonomous")
RC = {"font.size": 11, "axes.titlesize": 12, "axes.labelsize": 11, "legend.fontsize": 9, "figure.dpi": 110}


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path | None) -> Path | None:
    """Write and close the figure; with no path (drawn into the caller's Axes) leave it to the caller."""
    if path is None:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    _plt().close(fig)
    return path


def _subplots(plt: Any, ax: Any, nrows: int = 1, ncols: int = 1, **kw: Any) -> tuple[Any, Any]:
    """``plt.subplots(nrows, ncols, **kw)``, or the caller's Axes (``nrows * ncols`` of them) and their figure."""
    if ax is None:
        return plt.subplots(nrows, ncols, **kw)
    axs = np.asarray(ax, dtype=object)
    if axs.size != nrows * ncols:
        raise InputError(f"ax: this figure draws into {nrows * ncols} Axes, got {axs.size}")
    shape = (nrows, ncols) if not kw.get("squeeze", True) else tuple(k for k in (nrows, ncols) if k != 1)
    return axs.flat[0].figure, (axs.reshape(shape) if shape else axs.flat[0])


def _runs(sim: dict[str, Any] | None, controller: str) -> list[dict[str, Any]]:
    if not sim:
        return []
    return [r for r in sim.get("runs", []) if r["controller"] == controller]


# --------------------------------------------------------------------------- slices and view box
def _slice(model: ResultModel) -> tuple[int, int, np.ndarray]:
    """The plotted axes (i, j) and the point whose other coordinates are held fixed."""
    names = list(model.states)
    axes = list(model.plot.get("axes") or names[:2])
    if len(axes) != 2 or any(a not in names for a in axes) or axes[0] == axes[1]:
        raise InputError(f"problem.plot.axes: need two different states of {names}, got {axes}")
    fixed = np.zeros(model.n)
    for k, v in (model.plot.get("fix") or {}).items():
        if k not in names:
            raise InputError(f"problem.plot.fix: {k!r} is not a state")
        try:
            fixed[names.index(k)] = float(v)
        except (TypeError, ValueError):
            raise InputError(f"problem.plot.fix.{k}: must be a number") from None
    return names.index(axes[0]), names.index(axes[1]), fixed


def _grid_points(i: int, j: int, fixed: np.ndarray, box: np.ndarray, res: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    xs = np.linspace(box[0, 0], box[0, 1], res)
    ys = np.linspace(box[1, 0], box[1, 1], res)
    XX, YY = np.meshgrid(xs, ys)
    pts = np.repeat(fixed[None, :], XX.size, axis=0)
    pts[:, i], pts[:, j] = XX.ravel(), YY.ravel()
    return XX, YY, pts


def _unsafe_value(S: list[Poly], pts: np.ndarray) -> np.ndarray:
    """``min_k p_k``: >= 0 exactly inside the unsafe set."""
    return np.min(np.stack([p.evaluate(pts) for p in S]), axis=0)


def _extent(mask: np.ndarray, XX: np.ndarray, YY: np.ndarray) -> np.ndarray | None:
    if not mask.any():
        return None
    return np.array([[XX[mask].min(), XX[mask].max()], [YY[mask].min(), YY[mask].max()]])


def _union(a: np.ndarray, b: np.ndarray | None) -> np.ndarray:
    if b is None:
        return a
    return np.array([[min(a[0, 0], b[0, 0]), max(a[0, 1], b[0, 1])], [min(a[1, 0], b[1, 0]), max(a[1, 1], b[1, 1])]])


def view_box(model: ResultModel, sim: dict[str, Any] | None, i: int, j: int, fixed: np.ndarray) -> np.ndarray:
    """A view that shows the domain, the unsafe sets and the initial states, and the initial safe set when
    it is not much larger (the final safe set may be a huge thin ellipse: it is clipped, not fitted)."""
    dom = model.domain[[i, j]]
    box = dom.copy()
    if sim:
        X0 = np.array(sim.get("initial_states") or np.zeros((0, model.n)), dtype=float).reshape(-1, model.n)
        if X0.size:
            box = _union(box, np.array([[X0[:, i].min(), X0[:, i].max()], [X0[:, j].min(), X0[:, j].max()]]))
    # search the unsafe sets in a box 5 times the domain's size
    span = np.maximum(dom[:, 1] - dom[:, 0], 1e-9)
    big = np.stack([dom[:, 0] - 2 * span, dom[:, 1] + 2 * span], axis=1)
    XX, YY, pts = _grid_points(i, j, fixed, big, 301)
    for S in model.unsafe:
        box = _union(box, _extent((_unsafe_value(S, pts) >= 0).reshape(XX.shape), XX, YY))
    if model.h0 is not None:
        e0 = _extent((model.h0.evaluate(pts) >= 0).reshape(XX.shape), XX, YY)
        if e0 is not None and np.all(e0[:, 1] - e0[:, 0] <= 3 * (box[:, 1] - box[:, 0])):
            box = _union(box, e0)
    pad = 0.08 * (box[:, 1] - box[:, 0])
    return np.stack([box[:, 0] - pad, box[:, 1] + pad], axis=1)


# --------------------------------------------------------------------------- safe_set.png
def plot_safe_set(data: dict[str, Any], path: Path | None, sim: dict[str, Any] | None = None, ax: Any = None
                  ) -> Path | None:
    """Unsafe sets, safe sets of the initial and final policy, the domain, level sets of V, trajectories.

    ``ax``: draw into this Axes (two stacked Axes for n = 1) instead of a new figure; ``path`` may then be None.
    """
    model = model_from_result(data)
    sim = sim if sim is not None else data.get("simulation")
    if model.n == 1:
        return _plot_interval(model, path, sim, ax)
    plt = _plt()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    i, j, fixed = _slice(model)
    box = view_box(model, sim, i, j, fixed)
    XX, YY, pts = _grid_points(i, j, fixed, box, 400)
    with plt.rc_context(RC):
        fig, ax = _subplots(plt, ax, figsize=(7.5, 6.5))
        handles: list[Any] = []
        if model.h is not None:
            hv = model.h.evaluate(pts).reshape(XX.shape)
            if (hv >= 0).any():
                ax.contourf(XX, YY, hv, levels=[0, np.inf], colors=["tab:green"], alpha=0.12)
                if hv.min() < 0:
                    ax.contour(XX, YY, hv, levels=[0], colors=["tab:green"], linewidths=2.2)
            handles.append(Patch(facecolor="tab:green", alpha=0.25, edgecolor="tab:green", linewidth=2,
                                 label=f"safe set h >= 0, final (iterate {model.final_index})"))
        if model.h0 is not None:
            h0 = model.h0.evaluate(pts).reshape(XX.shape)
            if h0.min() < 0 < h0.max():
                ax.contour(XX, YY, h0, levels=[0], colors=["tab:purple"], linewidths=1.8, linestyles="--")
            handles.append(Line2D([], [], color="tab:purple", ls="--", lw=1.8, label="safe set h0 >= 0, initial policy"))
        visible = 0
        for k, S in enumerate(model.unsafe):
            uv = _unsafe_value(S, pts).reshape(XX.shape)
            if (uv >= 0).any():
                visible += 1
                ax.contourf(XX, YY, uv, levels=[0, np.inf], colors=["tab:red"], alpha=0.55)
                ax.contour(XX, YY, uv, levels=[0], colors=["darkred"], linewidths=1.0)
                (r, c) = np.unravel_index(np.argmax(uv), uv.shape)
                ax.annotate(f"X_u{k + 1}", (XX[r, c], YY[r, c]), ha="center", va="center", fontsize=9,
                            color="white", weight="bold")
        if model.unsafe:
            label = "unsafe sets" if visible else "unsafe sets (none in this view)"
            handles.append(Patch(facecolor="tab:red", alpha=0.55, edgecolor="darkred", label=label))
        dom = model.domain[[i, j]]
        ax.add_patch(Rectangle((dom[0, 0], dom[1, 0]), dom[0, 1] - dom[0, 0], dom[1, 1] - dom[1, 0], fill=False,
                               ec="black", lw=1.3, ls="-."))
        handles.append(Line2D([], [], color="black", ls="-.", lw=1.3, label="domain Omega"))
        if model.V is not None:
            Vv = model.V.evaluate(pts).reshape(XX.shape)
            levels = _value_levels(model, sim, Vv)
            if len(levels):
                cs = ax.contour(XX, YY, Vv, levels=levels, colors=["0.45"], linewidths=0.7)
                ax.clabel(cs, fmt="%.2g", fontsize=8)
                handles.append(Line2D([], [], color="0.45", lw=0.7, label="level sets of V (final)"))
        for ctrl in ("lqr_cbf", "safe", "autonomous"):
            runs = _runs(sim, ctrl)
            colour, ls = STYLE[ctrl]
            for r in runs:
                X = np.array(r["x"], dtype=float).reshape(-1, model.n)
                if X.shape[0]:
                    ax.plot(X[:, i], X[:, j], color=colour, ls=ls, lw=1.6)
            if runs:
                handles.append(Line2D([], [], color=colour, ls=ls, lw=1.6, label=f"trajectories: {LABELS[ctrl]}"))
        if sim and sim.get("initial_states"):
            X0 = np.array(sim["initial_states"], dtype=float).reshape(-1, model.n)
            ax.plot(X0[:, i], X0[:, j], "o", color="black", ms=5, mfc="white", zorder=5)
            handles.append(Line2D([], [], marker="o", color="black", mfc="white", ls="", label="initial states"))
        ax.plot([fixed[i]], [fixed[j]], "+", color="black", ms=9)
        ax.set_xlim(box[0]), ax.set_ylim(box[1])
        ax.set_aspect("equal")
        ax.set_xlabel(model.states[i]), ax.set_ylabel(model.states[j])
        title = f"{model.name}: safe sets, unsafe sets and closed-loop trajectories"
        if model.n > 2:
            others = ", ".join(f"{model.states[k]} = {fixed[k]:g}" for k in range(model.n) if k not in (i, j))
            title += f"\nslice {others} (trajectories projected)"
        ax.set_title(title)
        ax.grid(alpha=0.25)
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0, frameon=False)
        return _save(fig, path)


def _value_levels(model: ResultModel, sim: dict[str, Any] | None, Vv: np.ndarray) -> np.ndarray:
    """Levels of V: its values at the initial states when there are some, else quantiles over the view."""
    vals: list[float] = []
    for r in _runs(sim, "safe") + _runs(sim, "autonomous"):
        if r.get("V_x0") is not None:
            vals.append(float(r["V_x0"]))
    if not vals and np.isfinite(Vv).any():
        vals = list(np.quantile(Vv[np.isfinite(Vv)], [0.05, 0.15, 0.3, 0.5]))
    if not vals or not np.isfinite(Vv).any():
        return np.zeros(0)
    levels = np.unique(np.round(np.array(vals), 6))
    levels = levels[(levels > Vv.min()) & (levels < Vv.max())]
    if len(levels) == 1:
        levels = np.array([levels[0] / 4, levels[0] / 2, levels[0]])
    return levels


def _intervals(mask: np.ndarray, xs: np.ndarray) -> list[tuple[float, float]]:
    """Maximal runs of True in ``mask`` as (start, width) pairs."""
    out = []
    m = np.concatenate([[False], mask, [False]]).astype(int)
    d = np.diff(m)
    for a, b in zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0], strict=True):
        out.append((float(xs[a]), float(xs[b - 1] - xs[a])))
    return out


def _plot_interval(model: ResultModel, path: Path | None, sim: dict[str, Any] | None, ax: Any = None) -> Path | None:
    """n = 1: the sets as intervals on the line, with V and the barriers below."""
    plt = _plt()
    lo, hi = model.domain[0]
    span = hi - lo
    xs = np.linspace(lo - 2 * span, hi + 2 * span, 4001)
    pts = xs[:, None]
    with plt.rc_context(RC):
        fig, (ax, ax2) = _subplots(plt, ax, 2, 1, figsize=(8, 5.5), sharex=True, gridspec_kw={"height_ratios": [1, 1.4]})
        rows = [("domain Omega", np.array((xs >= lo) & (xs <= hi)), "0.3")]
        if model.h0 is not None:
            rows.append(("safe set, initial", model.h0.evaluate(pts) >= 0, "tab:purple"))
        if model.h is not None:
            rows.append(("safe set, final", model.h.evaluate(pts) >= 0, "tab:green"))
        for k, S in enumerate(model.unsafe):
            rows.append((f"unsafe X_u{k + 1}", _unsafe_value(S, pts) >= 0, "tab:red"))
        for y, (_label, mask, colour) in enumerate(rows):
            ax.broken_barh(_intervals(mask, xs), (y - 0.35, 0.7), color=colour, alpha=0.7)
        ax.set_yticks(range(len(rows)), [r[0] for r in rows])
        if sim and sim.get("initial_states"):
            x0 = np.array(sim["initial_states"], dtype=float).reshape(-1)
            ax.plot(x0, np.zeros_like(x0), "o", color="black", mfc="white", ms=6, label="initial states", zorder=5)
            ax.legend(loc="upper left", fontsize=8)
        ax.set_title(f"{model.name}: sets on the line {model.states[0]}")
        ax.grid(axis="x", alpha=0.3)
        for p, label, colour in ((model.V, "V (final)", "tab:blue"), (model.h, "h (final)", "tab:green"),
                                 (model.h0, "h0 (initial)", "tab:purple")):
            if p is not None:
                ax2.plot(xs, p.evaluate(pts), color=colour, label=label)
        ax2.axhline(0, color="black", lw=0.7)
        ax2.set_xlabel(model.states[0])
        ax2.legend()
        ax2.grid(alpha=0.3)
        # view: the domain and every set found within two domain widths of it, plus a margin
        shown = np.zeros_like(xs, dtype=bool)
        for _label, mask, _colour in rows:
            if _label.startswith("unsafe") or mask.sum() < 0.5 * len(xs):
                shown |= mask
        a, b = min(lo, xs[shown].min()) if shown.any() else lo, max(hi, xs[shown].max()) if shown.any() else hi
        a, b = a - 0.08 * (b - a), b + 0.08 * (b - a)
        ax2.set_xlim(a, b)
        vis = (xs >= a) & (xs <= b)
        ys = [p.evaluate(pts[vis]) for p in (model.V, model.h, model.h0) if p is not None]
        if ys:
            allv = np.concatenate(ys)
            ax2.set_ylim(max(allv.min(), -5 * abs(allv.max())) - 0.1, allv.max() * 1.1 + 0.1)
        return _save(fig, path)


# --------------------------------------------------------------------------- states.png
def _settle_time(sim: dict[str, Any], n: int) -> float:
    """A time by which every plotted trajectory has settled (|x| below 1% of its start), capped at the horizon."""
    t = np.array(sim["t"], dtype=float)
    T = float(t[-1])
    worst = 0.0
    for r in sim["runs"]:
        X = np.array(r["x"], dtype=float).reshape(-1, n)
        if X.shape[0] < 2:
            continue
        nrm = np.linalg.norm(X, axis=1)
        big = np.nonzero(nrm > 0.01 * max(nrm[0], 1e-12))[0]
        k = int(big[-1]) + 1 if big.size else 0
        worst = max(worst, float(t[min(k, len(t) - 1)]))
    return min(T, max(1.5 * worst, 0.05 * T))


def plot_states(data: dict[str, Any], path: Path | None, sim: dict[str, Any] | None = None, which: int = 2,
                ax: Any = None) -> Path | None:
    """Each state over time for every controller, from the first ``which`` initial states (``ax``: n Axes)."""
    model = model_from_result(data)
    sim = sim if sim is not None else data.get("simulation")
    plt = _plt()
    from matplotlib.lines import Line2D

    B = model.bounds if ax is None else None  # a caller's Axes: the states only
    rows = model.n + (model.m if B is not None else 0)
    with plt.rc_context(RC):
        fig, axes = _subplots(plt, ax, rows, 1, figsize=(8, 2.4 * rows + 0.8), sharex=True, squeeze=False)
        axes = axes[:, 0]
        if not sim or not sim.get("runs"):
            axes[0].text(0.5, 0.5, "no simulation", ha="center", transform=axes[0].transAxes)
            return _save(fig, path)
        t = np.array(sim["t"], dtype=float)
        X0 = np.array(sim["initial_states"], dtype=float).reshape(-1, model.n)
        picks = list(range(min(which, X0.shape[0])))
        widths = {0: 1.8, 1: 1.2}
        ctrls = [c["id"] for c in sim.get("controllers", []) if c["id"] in SHOWN]
        for r in sim["runs"]:
            if r["x0_index"] not in picks or r["controller"] not in ctrls:
                continue
            X = np.array(r["x"], dtype=float).reshape(-1, model.n)
            colour, ls = STYLE.get(r["controller"], ("tab:green", "-"))
            lw = widths.get(picks.index(r["x0_index"]), 1.0) * (2.2 if r["controller"] == "initial" else 1.0)
            for k in range(model.n):
                axes[k].plot(t[: X.shape[0]], X[:, k], color=colour, ls=ls, lw=lw,
                             alpha=1.0 if picks.index(r["x0_index"]) == 0 else 0.6,
                             zorder=1 if r["controller"] == "initial" else 2)
            if r["outcome"] != "ok" and X.shape[0]:
                axes[0].annotate(r["outcome"], (t[X.shape[0] - 1], X[-1, 0]), fontsize=8, color=colour)
            if B is not None and r.get("u"):
                _plot_inputs(axes[model.n:], t, r, colour, ls, lw)
        if B is not None:
            for j in range(model.m):
                a = axes[model.n + j]
                for b in B[j]:
                    if np.isfinite(b):
                        a.axhline(b, color="tab:red", ls="--", lw=1.0)
                a.set_ylabel(f"{model.inputs[j]} (bounds dashed)")
                a.grid(alpha=0.3)
        for k in range(model.n):
            axes[k].set_ylabel(model.states[k])
            axes[k].grid(alpha=0.3)
            axes[k].axhline(0, color="black", lw=0.5)
        axes[-1].set_xlabel("time t")
        t_end = _settle_time({**sim, "runs": [r for r in sim["runs"] if r["x0_index"] in picks]}, model.n)
        for a in axes:  # (shared x axes for a figure of our own; the caller's Axes may not share)
            a.set_xlim(0, t_end)
        handles = [Line2D([], [], color=STYLE[c][0], ls=STYLE[c][1], lw=4 if c == "initial" else 1.8, label=LABELS[c])
                   for c in ctrls]
        for p in picks:
            x0 = ", ".join(f"{v:.3g}" for v in X0[p])
            handles.append(Line2D([], [], color="0.3", lw=widths.get(picks.index(p), 1),
                                  alpha=1.0 if picks.index(p) == 0 else 0.6, label=f"x0 = ({x0})"))
        axes[0].legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0, frameon=False)
        axes[0].set_title(f"{model.name}: closed-loop states over time")
        return _save(fig, path)


def _plot_inputs(axes: Any, t: np.ndarray, run: dict[str, Any], colour: Any, ls: Any, lw: float) -> None:
    """A run's inputs (before saturation), with crosses at the times its filter was infeasible."""
    U = np.array(run["u"], dtype=float)
    U = U.reshape(U.shape[0], -1)
    tt = t[: U.shape[0]]
    for j in range(min(U.shape[1], len(axes))):
        axes[j].plot(tt, U[:, j], color=colour, ls=ls, lw=lw)
        bad = np.isin(tt, np.array(run.get("infeasible_t") or [], dtype=float))
        if bad.any():
            axes[j].plot(tt[bad], U[bad, j], "x", color="tab:red", ms=5)


# --------------------------------------------------------------------------- convergence.png
def plot_convergence(data: dict[str, Any], path: Path | None, sim: dict[str, Any] | None = None, ax: Any = None
                     ) -> Path | None:
    """Per iteration: int_Omega V, delta, the intervention int ||u_safe||^2 and the safe-set size (``ax``: 2x2 Axes)."""
    model = model_from_result(data)
    plt = _plt()

    def series(key: str) -> tuple[np.ndarray, np.ndarray]:
        idx, vals = [], []
        for k, it in enumerate(model.iterates):
            v = it.get("delta") if key == "delta" else (it.get("objective") or {}).get(key)
            if v == "inf":
                v = np.inf
            if v is not None:
                idx.append(int(it.get("index", k)))
                vals.append(float(v))
        return np.array(idx), np.array(vals)

    panels = [("int_V", "int_Omega V dx", "value (performance)"), ("delta", "delta", "slack delta (0: cost bound holds)"),
              ("intervention", "int_Omega ||u_safe||_R^2 dx", "safety intervention"),
              ("safe_area", "safe-set size", "safe set {h >= 0} (area / volume)")]
    with plt.rc_context(RC):
        own = ax is None
        fig, axes = _subplots(plt, ax, 2, 2, figsize=(10, 7), sharex=True)
        for ax, (key, ylabel, title) in zip(axes.ravel(), panels, strict=True):
            x, y = series(key)
            ax.set_title(title)
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            fin = np.isfinite(y)
            if not fin.any():
                ax.text(0.5, 0.5, "not recorded", ha="center", va="center", transform=ax.transAxes)
                continue
            ax.plot(x[fin], y[fin], "o-", color="tab:blue")
            yf = y[fin]
            if key in ("intervention", "safe_area") and np.all(yf > 0) and yf.max() / yf.min() > 50:
                ax.set_yscale("log")
            if key == "delta" and np.all(yf == 0):
                ax.set_ylim(-1, 1)
                ax.text(0.5, 0.8, "delta = 0 at every iterate", ha="center", transform=ax.transAxes)
            for xi in x[~fin]:
                ax.annotate("inf", (xi, yf.max()), ha="center", fontsize=8)
        for ax in axes[1]:
            ax.set_xlabel("iteration")
            ax.xaxis.get_major_locator().set_params(integer=True)
        if own:
            fig.suptitle(f"{model.name}: policy iteration (every iterate certified)")
            fig.tight_layout()
        return _save(fig, path)


# --------------------------------------------------------------------------- cost.png
def plot_cost(data: dict[str, Any], path: Path | None, sim: dict[str, Any] | None = None, ax: Any = None
              ) -> Path | None:
    """J / J_opt per controller and initial state (J itself when there is no optimum)."""
    model = model_from_result(data)
    sim = sim if sim is not None else data.get("simulation")
    plt = _plt()
    with plt.rc_context(RC):
        nctrl = len([c for c in (sim or {}).get("controllers", []) if c["id"] in SHOWN])
        fig, ax = _subplots(plt, ax, figsize=(max(6.0, 0.35 * len((sim or {}).get("initial_states", []))
                                                  * max(nctrl, 4) + 3), 4.8))
        if not sim or not sim.get("runs"):
            ax.text(0.5, 0.5, "no simulation", ha="center", transform=ax.transAxes)
            return _save(fig, path)
        ctrls = [c["id"] for c in sim["controllers"] if c["id"] in SHOWN]
        has_opt = "optimal" in ctrls and any(r.get("J_over_J_opt") is not None for r in sim["runs"])
        key = "J_over_J_opt" if has_opt else "J"
        feedback = [c for c in ctrls if c != "optimal"] if has_opt else ctrls
        X0 = np.array(sim["initial_states"], dtype=float).reshape(-1, model.n)
        K = X0.shape[0]
        width = 0.8 / max(len(feedback), 1)
        vals = []
        any_unsafe = False
        for a, c in enumerate(feedback):
            y = np.full(K, np.nan)
            for r in _runs(sim, c):
                if r.get(key) is not None:
                    y[r["x0_index"]] = r[key]
            xpos = np.arange(K) - 0.4 + width * (a + 0.5)
            unsafe = np.zeros(K, dtype=bool)
            for r in _runs(sim, c):
                unsafe[r["x0_index"]] = bool(r.get("entered_unsafe"))
            bars = ax.bar(xpos, np.nan_to_num(y, nan=0.0), width * 0.9, color=STYLE[c][0], label=LABELS[c],
                          alpha=0.85, edgecolor="black", linewidth=0.5)
            for bar, bad in zip(bars, unsafe, strict=True):
                if bad:
                    bar.set_hatch("///")
                    bar.set_edgecolor("tab:red")
                    any_unsafe = True
            for xp, yv, bad in zip(xpos, y, unsafe, strict=True):
                if np.isnan(yv):
                    ax.annotate("no J", (xp, 0), ha="center", va="bottom", rotation=90, fontsize=8, color="tab:red")
                else:
                    ax.annotate(f"{yv:.3g}" + ("\nunsafe" if bad else ""), (xp, yv), ha="center", va="bottom",
                                fontsize=8, xytext=(0, 2), textcoords="offset points",
                                color="tab:red" if bad else "black")
            vals.extend(y[np.isfinite(y)].tolist())
        if has_opt:
            ax.axhline(1.0, color="black", lw=1, ls="--", label="constrained optimum (= 1)")
            ax.set_ylabel("J / J_opt  (cost over the horizon)")
        else:
            ax.set_ylabel("J (cost over the horizon)")
        if vals and max(vals) / max(min(vals), 1e-12) > 30:
            ax.set_yscale("log")
        elif vals and max(vals) > 0:
            ax.set_ylim(0, max(vals) * 1.25)
        ax.set_xticks(range(K), ["(" + ", ".join(f"{v:.2g}" for v in x0) + ")" for x0 in X0],
                      rotation=30 if K > 4 else 0)
        ax.set_xlabel("initial state (" + ", ".join(model.states) + ")")
        ratio = sim.get("J_safe_over_J_filtered_LQR")
        ax.set_title(f"{model.name}: cost of each controller relative to the optimum"
                     + ("" if ratio is None else f"\nJ_safe / J_filtered_LQR = {ratio:.4g} (median)"))
        ax.grid(axis="y", alpha=0.3)
        if any_unsafe:
            from matplotlib.patches import Patch

            ax.legend(handles=[*ax.get_legend_handles_labels()[0],
                               Patch(facecolor="white", edgecolor="tab:red", hatch="///",
                                     label="entered an unsafe set (J not comparable)")],
                      loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0, frameon=False)
        else:
            ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0, frameon=False)
        return _save(fig, path)


# --------------------------------------------------------------------------- all
PLOTTERS: dict[str, Callable[..., Path]] = {
    "safe_set.png": plot_safe_set,
    "states.png": plot_states,
    "convergence.png": plot_convergence,
    "cost.png": plot_cost,
}


def write_plots(data: dict[str, Any], out_dir: str | Path, sim: dict[str, Any] | None = None) -> list[Path]:
    """Write every figure of a result into ``out_dir``; returns the paths written."""
    out = Path(out_dir)
    sim = sim if sim is not None else data.get("simulation")
    return [fn(data, out / name, sim) for name, fn in PLOTTERS.items()]
