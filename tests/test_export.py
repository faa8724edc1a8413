"""`safepi export`: the emitted C, Python, CasADi, MATLAB and JSON code evaluates the certified polynomials of
result.json (1,000 random points, 1e-12 relative), the closed loop with the exported CasADi policy reproduces the
simulation's cost J (1e-9), the CBF filter is the min-norm solution of C4's constraint, and a tampered or failed
result is refused."""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from safepi_cli.cli import app
from safepi_cli.export import export, identifier
from safepi_cli.poly import Poly, lie_derivative
from safepi_cli.result import poly_from_json, problem_data

ROOT = Path(__file__).resolve().parents[1]
RTOL = 1e-12


@pytest.fixture(scope="module")
def ex1(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from safepi_cli.pipeline import solve
    from safepi_cli.spec import load_problem

    out = solve(load_problem(ROOT / "problems" / "example1.yaml"), tmp_path_factory.mktemp("ex1"))
    assert out.result.status == "certified"
    return out.path


class Reference:
    """The final iterate of a result file, evaluated by Poly (monomial sums, not Horner)."""

    def __init__(self, path: Path) -> None:
        data = json.loads(path.read_text())
        self.pd = problem_data(data["problem"])
        it = data["iterates"][-1]
        assert it["index"] == data["final"]["index"]
        names = self.pd.names
        self.V = poly_from_json(it["V"], names, "V")
        self.h = poly_from_json(it["h"], names, "h")
        self.Z = poly_from_json(it["Z"], names, "Z")
        self.u = [poly_from_json(p, names, "u") for p in it["policy"]]
        self.iterate = it
        dom = np.array(data["problem"]["domain"], dtype=float)
        rng = np.random.default_rng(14)
        self.X = dom[:, 0] + (dom[:, 1] - dom[:, 0]) * rng.random((1000, len(names)))

    @staticmethod
    def scale(p: Poly, X: np.ndarray) -> np.ndarray:
        """sum_i |c_i m_i(x)|: the natural scale of a floating-point evaluation of p."""
        return Poly(p.names, p.exps, np.abs(p.coefs)).evaluate(np.abs(X))

    def check(self, p: Poly, got: np.ndarray, X: np.ndarray | None = None) -> None:
        X = self.X if X is None else X
        want = p.evaluate(X)
        err = np.abs(np.asarray(got, dtype=float).reshape(want.shape) - want)
        bound = RTOL * np.maximum(self.scale(p, X), 1e-300)
        assert np.all(err <= bound), f"max relative error {np.max(err / bound) * RTOL:.3g}"

    def psi(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """dh/dx (f + g u) + Z h at (x, u), from the problem's f, g (independent of the exporter)."""
        grad = [g.evaluate(X) for g in self.h.gradient()]
        out = (self.Z * self.h).evaluate(X)
        for i in range(self.pd.n):
            rhs = self.pd.f[i].evaluate(X) + sum(self.pd.g[i][j].evaluate(X) * U[:, j] for j in range(self.pd.m))
            out = out + grad[i] * rhs
        return out


def _compile(src_dir: Path, name: str, tmp: Path) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler on this machine")
    driver = tmp / "driver.c"
    driver.write_text(f"""
#include <stdio.h>
#include "{name}.h"
int main(void) {{
    double x[{name.upper()}_NX], u[{name.upper()}_NU + 1], un[{name.upper()}_NU + 1], uf[{name.upper()}_NU + 1];
    while (1) {{
        for (int i = 0; i < {name.upper()}_NX; i++) if (scanf("%lf", &x[i]) != 1) return 0;
        for (int j = 0; j < {name.upper()}_NU; j++) if (scanf("%lf", &un[j]) != 1) return 1;
        {name}_policy(x, u);
        const int ok = {name}_filter(x, un, uf);
        printf("%.17g %.17g", {name}_value(x), {name}_barrier(x));
        for (int j = 0; j < {name.upper()}_NU; j++) printf(" %.17g", u[j]);
        for (int j = 0; j < {name.upper()}_NU; j++) printf(" %.17g", uf[j]);
        printf(" %d\\n", ok);
    }}
}}
""")
    exe = tmp / "driver"
    subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", f"-I{src_dir}",
                    str(driver), str(src_dir / f"{name}.c"), "-o", str(exe)], check=True, capture_output=True)
    return exe


def test_c_code_matches_the_result(ex1: Path, tmp_path: Path) -> None:
    ref = Reference(ex1)
    out = export(ex1, "c", tmp_path / "c", with_filter=True)
    assert sorted(p.name for p in out.files) == ["example1.c", "example1.h", "example1.manifest.json"]
    header = (tmp_path / "c" / "example1.h").read_text()
    for decl in ("double example1_value(const double *x);", "double example1_barrier(const double *x);",
                 "void example1_policy(const double *x, double *u);"):
        assert decl in header
    sha = __import__("hashlib").sha256(ex1.read_bytes()).hexdigest()
    assert sha in header and "J(x0) <= V(x0) for all x0 in the safe set" in header
    exe = _compile(tmp_path / "c", "example1", tmp_path)
    rng = np.random.default_rng(1)
    Un = rng.normal(scale=500.0, size=(ref.X.shape[0], 2))
    stdin = "\n".join(" ".join(repr(float(v)) for v in row) for row in np.hstack([ref.X, Un]))
    res = subprocess.run([str(exe)], input=stdin, capture_output=True, text=True, check=True)
    Y = np.array([[float(v) for v in ln.split()] for ln in res.stdout.splitlines()])
    assert Y.shape == (1000, 7) and np.all(Y[:, 6] == 1)
    ref.check(ref.V, Y[:, 0])
    ref.check(ref.h, Y[:, 1])
    for j in range(2):
        ref.check(ref.u[j], Y[:, 2 + j])
    _check_filter(ref, ref.X, Un, Y[:, 4:6])


def _check_filter(ref: Reference, X: np.ndarray, Un: np.ndarray, Uf: np.ndarray) -> None:
    """The filter's output satisfies C4's constraint; it is u_nom where u_nom does, else the R-projection."""
    psi_nom, psi_out = ref.psi(X, Un), ref.psi(X, Uf)
    scale = 1e-9 * (1 + np.abs(psi_nom) + np.abs(Un).sum(axis=1))
    assert np.all(psi_out >= -scale)
    keep = psi_nom >= 0
    assert keep.any() and (~keep).any()
    np.testing.assert_array_equal(Uf[keep], Un[keep])
    np.testing.assert_allclose(psi_out[~keep], 0.0, atol=scale.max())  # active: on the constraint
    # the correction is along R^-1 a' (a = dh/dx g): the min-norm direction
    grad = np.stack([g.evaluate(X) for g in ref.h.gradient()], axis=1)
    G = np.stack([np.stack([ref.pd.g[i][j].evaluate(X) for j in range(ref.pd.m)], axis=1) for i in range(ref.pd.n)],
                 axis=1)  # (K, n, m)
    a = np.einsum("ki,kij->kj", grad, G)
    d = (np.linalg.solve(ref.pd.R, a.T)).T
    corr = Uf - Un
    cross = corr[:, 0] * d[:, 1] - corr[:, 1] * d[:, 0]
    assert np.all(np.abs(cross[~keep]) <= 1e-9 * (np.abs(corr) .sum(axis=1) * np.abs(d).sum(axis=1))[~keep] + 1e-15)
    assert np.all(np.einsum("kj,kj->k", corr, d)[~keep] > 0)


def _import(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem + "_exported", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_python_module_matches_the_result(ex1: Path, tmp_path: Path) -> None:
    ref = Reference(ex1)
    export(ex1, "python", tmp_path, with_filter=True)
    mod = _import(tmp_path / "example1.py")
    ref.check(ref.V, mod.value(ref.X))
    ref.check(ref.h, mod.barrier(ref.X))
    U = mod.policy(ref.X)
    assert U.shape == (1000, 2)
    for j in range(2):
        ref.check(ref.u[j], U[:, j])
    assert np.shape(mod.value(ref.X[0])) == () and mod.policy(ref.X[0]).shape == (2,)
    assert mod.value(ref.X.reshape(10, 100, 2)).shape == (10, 100)
    # the certified policy passes its own filter unchanged: C4 holds for it at every x
    np.testing.assert_array_equal(mod.safety_filter(ref.X, U), U)
    Un = np.random.default_rng(2).normal(scale=500.0, size=U.shape)
    _check_filter(ref, ref.X, Un, mod.safety_filter(ref.X, Un))
    assert mod.PROVENANCE["iterate"] == ref.iterate["index"] and mod.PROVENANCE["verified"] is True


def test_casadi_function_matches_the_result(ex1: Path, tmp_path: Path) -> None:
    import casadi as ca

    ref = Reference(ex1)
    export(ex1, "casadi", tmp_path, with_filter=True)
    F = ca.Function.load(str(tmp_path / "example1.casadi"))
    assert F.name_in() == ["x"] and F.name_out() == ["value", "barrier", "policy"]
    V, h, U = (np.array(v) for v in F.map(1000)(ref.X.T))
    ref.check(ref.V, V.ravel())
    ref.check(ref.h, h.ravel())
    for j in range(2):
        ref.check(ref.u[j], U[j])
    Ff = ca.Function.load(str(tmp_path / "example1_filter.casadi"))
    Un = np.random.default_rng(3).normal(scale=500.0, size=(1000, 2))
    _check_filter(ref, ref.X, Un, np.array(Ff.map(1000)(ref.X.T, Un.T)).T)


def test_closed_loop_with_exported_policy_reproduces_the_simulation(ex1: Path, tmp_path: Path) -> None:
    """CVODES on f + g u with u the exported CasADi policy: the same J as `safepi plot`'s simulation (1e-9)."""
    import casadi as ca

    from safepi_cli.simulate import simulate_result

    data = json.loads(ex1.read_text())
    sim = simulate_result(data, optimum=False)
    export(ex1, "casadi", tmp_path)
    F = ca.Function.load(str(tmp_path / "example1.casadi"))
    pd = problem_data(data["problem"])
    x, c = ca.SX.sym("x", pd.n), ca.SX.sym("c")
    u = F(x)[2]
    rhs = ca.vertcat(*[pd.f[i].to_casadi(x) + sum(pd.g[i][j].to_casadi(x) * u[j] for j in range(pd.m))
                       for i in range(pd.n)])
    cost = pd.q.to_casadi(x) + ca.mtimes([u.T, ca.DM(pd.R), u])
    grid = np.array(sim["t"], dtype=float)  # the simulation's output grid (CVODES stops at each point)
    integ = ca.integrator("exported", "cvodes", {"x": ca.vertcat(x, c), "ode": ca.vertcat(rhs, cost)}, 0.0, grid[1:],
                          {"reltol": 1e-10, "abstol": 1e-10, "max_num_steps": 20000})
    runs = [r for r in sim["runs"] if r["controller"] == "safe"]
    assert len(runs) == 4 and all(r["J"] is not None for r in runs)
    for r in runs:
        J = float(np.array(integ(x0=np.r_[r["x0"], 0.0])["xf"])[-1, -1])
        assert J == pytest.approx(r["J"], rel=1e-9)


def test_matlab_and_json(ex1: Path, tmp_path: Path) -> None:
    ref = Reference(ex1)
    out = export(ex1, "matlab", tmp_path / "m", with_filter=True)
    assert {p.name for p in out.files} >= {"example1_value.m", "example1_barrier.m", "example1_policy.m",
                                          "example1_filter.m"}
    # evaluate the MATLAB expressions (x1 = x(1,:) ..., element-wise products) on the test points
    env = {"x1": ref.X[:, 0], "x2": ref.X[:, 1]}

    def matlab_rhs(file: str, lhs: str) -> np.ndarray:
        text = (tmp_path / "m" / file).read_text()
        line = next(ln for ln in text.splitlines() if ln.startswith(f"{lhs} = zeros(1, K) + "))
        expr = line.removeprefix(f"{lhs} = zeros(1, K) + ").removesuffix(";").replace(".*", "*")
        return eval(expr, dict(env))  # noqa: S307 - our own generated text, as Python (same operators)

    assert (tmp_path / "m" / "example1_value.m").read_text().startswith("function v = example1_value(x)\n")
    ref.check(ref.V, matlab_rhs("example1_value.m", "v"))
    ref.check(ref.h, matlab_rhs("example1_barrier.m", "h"))
    for j in range(2):
        ref.check(ref.u[j], matlab_rhs("example1_policy.m", f"u({j + 1},:)"))
    export(ex1, "json", tmp_path / "j")
    d = json.loads((tmp_path / "j" / "example1.json").read_text())
    assert d["value"] == ref.iterate["V"] and d["barrier"] == ref.iterate["h"] and d["policy"] == ref.iterate["policy"]
    assert d["provenance"]["iterate"] == ref.iterate["index"]


def test_export_is_deterministic_and_takes_an_iterate(ex1: Path, tmp_path: Path) -> None:
    for to in ("c", "python", "casadi", "matlab", "json"):
        a = export(ex1, to, tmp_path / "a" / to, with_filter=True)
        b = export(ex1, to, tmp_path / "b" / to, with_filter=True)
        for pa, pb in zip(a.files, b.files, strict=True):
            assert pa.read_bytes() == pb.read_bytes(), pa
    r = CliRunner().invoke(app, ["export", str(ex1), "--to", "python", "--iterate", "0", "--out", str(tmp_path / "i0")])
    assert r.exit_code == 0, r.output
    mod = _import(tmp_path / "i0" / "example1.py")
    data = json.loads(ex1.read_text())
    V0 = poly_from_json(data["iterates"][0]["V"], tuple(data["problem"]["states"]), "V0")
    X = Reference(ex1).X
    np.testing.assert_allclose(mod.value(X), V0.evaluate(X), rtol=1e-12, atol=1e-14)
    r = CliRunner().invoke(app, ["export", str(ex1), "--to", "c", "--iterate", "99", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "no iterate 99" in r.output


def test_tampered_or_failed_result_is_refused(ex1: Path, tmp_path: Path) -> None:
    data = json.loads(ex1.read_text())
    bad = json.loads(json.dumps(data))
    it = bad["iterates"][-1]
    it["V"]["coefficients"] = [-c for c in it["V"]["coefficients"]]  # -V is not positive definite: C1 fails
    path = tmp_path / "tampered.json"
    path.write_text(json.dumps(bad))
    runner = CliRunner()
    r = runner.invoke(app, ["export", str(path), "--to", "c", "--out", str(tmp_path / "t")])
    assert r.exit_code == 1 and "does not verify" in r.output and "C1" in r.output
    assert not (tmp_path / "t").exists()
    r = runner.invoke(app, ["export", str(path), "--to", "c", "--no-verify", "--out", str(tmp_path / "nv")])
    assert r.exit_code == 0 and "warning: --no-verify" in r.output
    assert "NOT VERIFIED" in (tmp_path / "nv" / "example1.c").read_text()
    failed = json.loads(json.dumps(data))
    failed["status"] = "failed"
    fpath = tmp_path / "failed.json"
    fpath.write_text(json.dumps(failed))
    r = runner.invoke(app, ["export", str(fpath), "--to", "json", "--out", str(tmp_path / "f")])
    assert r.exit_code == 1 and "--iterate" in r.output and not (tmp_path / "f").exists()


def test_a_failed_run_exports_a_certified_iterate_on_request(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A run that fails at iteration 2 (as in test_solve) keeps iterates 0 and 1: export refuses the run, exports
    iterate 1 when asked, and that code evaluates iterate 1's V."""
    from safepi_cli import synthesis
    from safepi_cli.errors import InfeasibleError

    real = synthesis.Synthesis._iteration

    def failing(self, i, prev):
        if i == 2:
            raise InfeasibleError("iteration 2: forced failure", condition="C2")
        return real(self, i, prev)

    monkeypatch.setattr(synthesis.Synthesis, "_iteration", failing)
    from safepi_cli.pipeline import solve
    from safepi_cli.spec import load_problem

    out = solve(load_problem(ROOT / "problems" / "example1.yaml"), tmp_path)
    assert out.data["status"] == "failed" and [it["index"] for it in out.data["iterates"]] == [0, 1]
    runner = CliRunner()
    r = runner.invoke(app, ["export", str(out.path), "--to", "python", "--out", str(tmp_path / "a")])
    assert r.exit_code == 1 and "status 'failed'" in r.output
    r = runner.invoke(app, ["export", str(out.path), "--to", "python", "--iterate", "1", "--out", str(tmp_path / "b")])
    assert r.exit_code == 0, r.output
    mod = _import(tmp_path / "b" / "example1.py")
    V1 = poly_from_json(out.data["iterates"][1]["V"], ("x1", "x2"), "V1")
    X = np.random.default_rng(8).uniform(-1, 1, size=(200, 2))
    np.testing.assert_allclose(mod.value(X), V1.evaluate(X), rtol=1e-12, atol=1e-14)


def test_lie_derivative_of_the_filter_is_c4(ex1: Path) -> None:
    """psi(x, u_cert(x)) is the C4 polynomial: non-negative at every sampled x (it is SOS)."""
    ref = Reference(ex1)
    U = np.stack([u.evaluate(ref.X) for u in ref.u], axis=1)
    c4 = lie_derivative(ref.h, [ref.pd.f[i] + sum((ref.pd.g[i][j] * ref.u[j] for j in range(2)), Poly.zero(ref.pd.names))
                                for i in range(2)]) + ref.Z * ref.h
    np.testing.assert_allclose(ref.psi(ref.X, U), c4.evaluate(ref.X), rtol=1e-9, atol=1e-9)
    assert c4.evaluate(ref.X).min() >= -1e-9


def test_identifier() -> None:
    assert identifier("my-robot.v2") == "my_robot_v2"
    assert identifier("2d") == "p_2d"
    assert identifier("double") == "p_double"
    assert identifier("lambda") == "p_lambda"
    assert identifier("a--b") == "a_b"


def test_no_unsafe_set_and_input_bounds(tmp_path: Path) -> None:
    """Without unsafe sets h = 1 and the filter passes u_nom through; input bounds become C constants."""
    from safepi_cli import load_problem, solve

    d = {"name": "lqr-2", "states": ["x1", "x2"], "inputs": ["u"], "dynamics": {"x1": "x2", "x2": "2*x1 - x2 + u"},
         "cost": {"q": "x1**2 + x2**2", "R": 1}, "initial_policy": {"u": "-6*x1 - 3*x2"}, "degrees": {"value": 2},
         "options": {"max_iterations": 3}}
    res = solve(load_problem(d), tmp_path)
    out = export(res.path, "c", tmp_path / "c", with_filter=True)
    assert out.controller.name == "lqr_2" and "The problem has no unsafe set" in (tmp_path / "c" / "lqr_2.h").read_text()
    exe = _compile(tmp_path / "c", "lqr_2", tmp_path)
    X = np.random.default_rng(4).uniform(-1, 1, size=(50, 2))
    Un = np.random.default_rng(5).normal(size=(50, 1))
    stdin = "\n".join(" ".join(repr(float(v)) for v in row) for row in np.hstack([X, Un]))
    Y = np.array([[float(v) for v in ln.split()] for ln in subprocess.run(
        [str(exe)], input=stdin, capture_output=True, text=True, check=True).stdout.splitlines()])
    np.testing.assert_array_equal(Y[:, 1], 1.0)
    np.testing.assert_array_equal(Y[:, 3], Un[:, 0])
    np.testing.assert_allclose(Y[:, 0], res.value(X), rtol=1e-12)
    np.testing.assert_allclose(Y[:, 2], res.policy(X)[:, 0], rtol=1e-12, atol=1e-15)
    # a result carrying input bounds (the actuator-limits issue): constants in C
    data = json.loads(res.path.read_text())
    data["problem"]["input_bounds"] = {"u": [-2.5, 4.0]}
    bounded = tmp_path / "bounded.json"
    bounded.write_text(json.dumps(data))
    export(bounded, "c", tmp_path / "b", verify=False)
    src = (tmp_path / "b" / "lqr_2.c").read_text()
    assert "const double lqr_2_u_min[LQR_2_NU] = {-2.5};" in src and "const double lqr_2_u_max[LQR_2_NU] = {4.0};" in src


def test_bounded_filter_is_the_box_qp(ex1: Path, tmp_path: Path) -> None:
    """With input bounds the C and Python filters solve min ||u - u_nom||_R^2 s.t. C4's constraint and the box
    (compared with Clarabel through cvxpy), and report the points where no input in the box satisfies it."""
    import cvxpy as cp

    ref = Reference(ex1)
    data = json.loads(ex1.read_text())
    lo, hi = np.array([-1.5, -1.0]), np.array([1.5, 2.0])
    data["problem"]["input_bounds"] = {"u1": [-1.5, 1.5], "u2": [-1.0, 2.0]}
    path = tmp_path / "result.json"
    path.write_text(json.dumps(data))
    export(path, "c", tmp_path / "c", with_filter=True, verify=False)
    export(path, "python", tmp_path / "py", with_filter=True, verify=False)
    r = CliRunner().invoke(app, ["export", str(path), "--to", "matlab", "--filter", "--no-verify", "--out",
                                 str(tmp_path / "m")])
    assert r.exit_code == 2 and "c and python only" in r.output
    exe = _compile(tmp_path / "c", "example1", tmp_path)
    X = np.random.default_rng(7).uniform(-3, 3, size=(3000, 2))  # beyond the safe set too: infeasible points
    Un = np.random.default_rng(6).normal(scale=3.0, size=(X.shape[0], 2))
    stdin = "\n".join(" ".join(repr(float(v)) for v in row) for row in np.hstack([X, Un]))
    Y = np.array([[float(v) for v in ln.split()] for ln in subprocess.run(
        [str(exe)], input=stdin, capture_output=True, text=True, check=True).stdout.splitlines()])
    Uc, ok = Y[:, 4:6], Y[:, 6] == 1
    Up = _import(tmp_path / "py" / "example1.py").safety_filter(X, Un)
    np.testing.assert_allclose(Up, Uc, rtol=1e-12, atol=1e-12)
    assert np.all((Uc >= lo) & (Uc <= hi))
    # where the box holds an input satisfying psi >= 0 (independently: max over the box of psi)
    grad = np.stack([g.evaluate(X) for g in ref.h.gradient()], axis=1)
    a = np.stack([sum(grad[:, i] * ref.pd.g[i][j].evaluate(X) for i in range(2)) for j in range(2)], axis=1)
    b = ref.psi(X, np.zeros_like(Un))
    best = b + np.where(a > 0, a * hi, a * lo).sum(axis=1)
    np.testing.assert_array_equal(ok, best >= 0)
    assert ok.sum() > 100 and (~ok).sum() > 10, (ok.sum(), (~ok).sum())
    np.testing.assert_array_equal(Uc[~ok], np.where(a > 0, hi, lo)[~ok])
    psi = ref.psi(X, Uc)
    assert np.all(psi[ok] >= -1e-9 * (1 + np.abs(b[ok])))
    clipped = np.clip(Un, lo, hi)
    keep = ok & (ref.psi(X, clipped) >= 0)
    np.testing.assert_array_equal(Uc[keep], clipped[keep])
    act = np.nonzero(ok & ~keep)[0][:60]
    assert len(act) >= 30
    Rd = np.diag(ref.pd.R)
    u = cp.Variable(2)
    un_p, a_p, b_p = cp.Parameter(2), cp.Parameter(2), cp.Parameter()
    qp = cp.Problem(cp.Minimize(cp.sum(cp.multiply(Rd, cp.square(u - un_p)))), [a_p @ u + b_p >= 0, u >= lo, u <= hi])
    for k in act:
        un_p.value, a_p.value, b_p.value = Un[k], a[k], float(b[k])
        qp.solve(solver=cp.CLARABEL)
        assert qp.status == "optimal"
        np.testing.assert_allclose(Uc[k], u.value, atol=1e-6 * (1 + np.abs(u.value).max()))
