"""Tables of a simulation (rich), for the CLI: one row per run, one per filtered nominal, bound warnings."""

from __future__ import annotations

from typing import Any

from .simulate import SHORT


def format_table(sim: dict[str, Any]) -> Any:
    """A :class:`rich.table.Table` of a simulation: one row per initial state and controller."""
    from rich import box
    from rich.table import Table

    def num(v: Any, digits: int = 4) -> str:
        return "-" if v is None else f"{v:.{digits}g}"

    s = sim.get("settings", {})
    ratio = sim.get("J_safe_over_J_filtered_LQR")
    head = "" if ratio is None else f"; J_safe / J_filtered_LQR = {num(ratio)} (median)"
    t = Table(title=f"closed loop over the horizon T = {s.get('horizon', '?')}: cost J, bound V(x0) (safe policy)"
                    + head,
              caption="u0 initial policy; +CBF: behind the CBF-QP filter with the final (h, Z), +CBF0: with (h0, Z0); "
                      "LQR of the linearization, PI without unsafe sets, nom the user's; optimum IPOPT (J*); "
                      "J/fLQR = J / J of LQR+CBF; interv. = int ||u - u_nom||_R^2 dt",
              box=box.SIMPLE_HEAD, pad_edge=False, collapse_padding=True)
    for col in ("x0", "ctrl", "outcome", "J", "J/J*", "J/fLQR", "V(x0)", "min h", "unsafe", "interv.", "|x(T)|"):
        t.add_column(col, justify="left" if col in ("ctrl", "outcome") else "right", no_wrap=True)
    for r in sim.get("runs", []):
        x0 = "(" + ",".join(f"{v:.3g}" for v in r["x0"]) + ")"
        V = num(r.get("V_x0"))
        if r.get("bound_applies") and r.get("bound_holds") is False:
            V = f"[bold red]{V} < J![/bold red]"
        elif r.get("bound_applies"):
            V = f"[green]{V}[/green]"
        entered = ",".join(str(j + 1) for j in r.get("entered_sets", [])) or "out"
        if entered != "out":
            entered = f"[red]IN {entered}[/red]"
        outcome = r["outcome"] if r["outcome"] == "ok" else f"[yellow]{r['outcome']}[/yellow]"
        if r.get("optimality"):
            outcome += f" ({r['optimality']})"
        if r.get("qp_infeasible_steps"):
            outcome += f" [red]QP infeasible x{r['qp_infeasible_steps']}[/red]"
        ratio = max((v for v in r.get("input_ratio") or [] if v is not None), default=None)
        if ratio is not None and ratio > 1 + 1e-9:
            outcome += f" [yellow]saturated (max |u|/bound {ratio:.3g})[/yellow]"
        t.add_row(x0, SHORT.get(r["controller"], r["controller"]), outcome, num(r.get("J")),
                  num(r.get("J_over_J_opt")), num(r.get("J_over_J_filtered_LQR")), V, num(r.get("h_min"), 3),
                  entered, num(r.get("intervention"), 3), num(r.get("final_distance"), 2))
    return t


def format_baselines(sim: dict[str, Any]) -> Any:
    """A :class:`rich.table.Table` of the filtered nominals: the safe policy's cost ratio and their worst case."""
    from rich import box
    from rich.table import Table

    def num(v: Any, digits: int = 4) -> str:
        return "-" if v is None else f"{v:.{digits}g}"

    t = Table(title="safe policy vs each nominal behind a CBF-QP filter: Js/J = J_safe / J_filtered, worst cases",
              caption="; ".join(sim.get("notes", [])), box=box.SIMPLE_HEAD, pad_edge=False, collapse_padding=True)
    for col in ("filtered", "h", "Js/J med", "Js/J max", "J/J* max", "interv", "min h", "unsafe", "QP inf",
                "failed"):
        t.add_column(col, justify="left" if col in ("filtered", "h") else "right", overflow="fold",
                     no_wrap=col in ("filtered", "h"))
    for c, b in (sim.get("baselines") or {}).items():
        bad = b.get("unsafe_entries") or b.get("qp_infeasible_steps")
        t.add_row(SHORT.get(c, c), "iter 0" if b.get("barrier", "").startswith("h0") else "final",
                  num(b.get("J_safe_over_J_median")), num(b.get("J_safe_over_J_max")), num(b.get("worst_J_over_J_opt")),
                  num(b.get("max_intervention"), 3), num(b.get("min_h"), 2),
                  f"[red]{b.get('unsafe_entries')}[/red]" if bad else str(b.get("unsafe_entries")),
                  str(b.get("qp_infeasible_steps")), str(b.get("not_ok")))
    return t


def bound_warnings(sim: dict[str, Any]) -> list[str]:
    """Loud messages for every violated certified bound J <= V(x0) (empty when all hold)."""
    return [
        f"CERTIFIED BOUND VIOLATED from x0 = {v['x0']}: J = {v['J']} > V(x0) = {v['V_x0']:.6g} "
        f"(delta = 0, x0 in the safe set; outcome {v['outcome']}) - this is a bug"
        for v in sim.get("bound_violations", [])
    ]
