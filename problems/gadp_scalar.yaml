# yaml-language-server: $schema=../docs/problem.schema.json
# GADP Demo #1: scalar polynomial system.
# Source: Y. Jiang & Z.-P. Jiang, "Global adaptive dynamic programming for continuous-time nonlinear
#   systems", IEEE TAC 60(11), 2015 (arXiv 1401.0020); code yu-jiang/radpbook, Chapter4_Example2/Ch4Ex2_main.m
#   (commit 88b9fa7d), published run in publish/Ch4Ex2/index.html.
# Data as in the code: dx = 0.01 x^2 + u, q = 0.01 x^2 + 0.01 x^4, R = 1, u1 = -0.05 x - 0.005 x^3
#   (K = [0.1 0 0.01], u = -K/2 [x; x^2; x^3]), V = monomials of degree 2..4, objective int_{-1}^{1} V dx.
# Published: int V_i = 0.103971, 0.0798941, 0.0761889 (then "Convergence has been attained").
# Exact optimum (HJB, closed form): V*(x) = x^3/150 + (101 x^2 + 100)^(3/2)/15150 - 20/303,
#   int_{-1}^{1} V* dx = 0.0758099: every certified V (delta = 0, global C2) must satisfy int V >= 0.0758099.
# No unsafe set: the safe set is the whole space (h = 1) and C2/C3 are global, exactly as in GADP.
# Published numbers are from learned (data-driven) SOS programs; ours are model-based: the same SOS program
# without identification error, so ours should be at or below the published values at every iteration.
name: gadp_scalar
description: Jiang & Jiang 2015 GADP Demo 1 - scalar system, no safety constraint (near-optimality test)
states: [x]
inputs: [u]
dynamics:
  x: 0.01*x**2 + u
cost:
  q: 0.01*x**2 + 0.01*x**4
  R: 1
initial_policy:
  u: -0.05*x - 0.005*x**3
domain: [[-1, 1]]
degrees: {value: 4, barrier: 2, safe_input: 3}
options: {max_iterations: 10, tolerance: 1.0e-4}
simulate: {horizon: 30, initial_states: [[1], [-1], [0.5]]}
expect:
  status: certified
  delta: 0
  tier: exact
  int_V_published: [0.103971, 0.0798941, 0.0761889]
  int_V_max: 0.0761889      # the published final value
  int_V_min: 0.0758099      # the exact optimum: a certified bound can never go below it
