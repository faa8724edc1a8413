# yaml-language-server: $schema=../docs/problem.schema.json
# Quarter-car active suspension with a cubic spring, 4 states, 1 input.
# Source: yu-jiang/radpbook Chapter4_Example1/Ch4Ex1_main.m (commit 88b9fa7d; model-based SOS policy
#   iteration, Jiang & Jiang, Robust Adaptive Dynamic Programming, Wiley 2017, Ch. 4), published run
#   publish/Ch4Ex1/index.html.
# Data: mb = 300, mw = 60, bs = 1000, ks = 16000, kt = 190000, kn = 0.1 ks;
#   f = A x + [0; -kn (x1-x3)^3/mb; 0; kn (x1-x3)^3/mw], g = B,
#   A = [0 1 0 0; -ks/mb -bs/mb ks/mb bs/mb; 0 0 0 1; ks/mw bs/mw (-ks-kt)/mw -bs/mw], B = [0; 10000/mb; 0; -10000/mw];
#   q = 100 x1^2 + x2^2 + x3^2 + x4^2, R = 1, u0 = 0 (the open loop is GAS),
#   Omega = [-0.5,0.5] x [-10,10] x [-0.5,0.5] x [-10,10], V of degree 2..4.
# Tuning: eps_V = 1e-4 (radpbook uses V - 1e-4 |x|^2 SOS), monotone off (as gadp_fault_tolerant).
# Published: int_Omega V_i = 11768.1, 9922.31, 8541.02, 6733.99, 4711.65, 3674.88, 3484.81, 3479.39, 3479.39,
#   3479.36 (SDPT3 reported termination codes -5/-6, "progress is bad": numerically marginal).
# Outcome here: global C2 for u0 = 0 has no strictly feasible point (the degree-6 part of C2,
#   -dV4/dx . e kn (x1-x3)^3 with e = [0, -1/mb, 0, 1/mw], is indefinite unless it vanishes, and the face it forces
#   is not a coordinate face: it lies along x1 - x3, so neither forced zeros nor diagonal facial reduction remove
#   it; the failure message names it). With no unsafe set, safepi then certifies the value on a compact invariant
#   sublevel set {h >= 0} of the linearization's Lyapunov function (C2 localized, delta = 0, exact): iterate 0 is
#   a cost bound on that set only, so its int V is not comparable with the published (global) sequence. The first
#   improvement would need delta > 0 on its set, so the run stops there and says so.
name: car_suspension
description: radpbook Ch4 Ex1 - quarter-car suspension with cubic spring, a numerical-robustness case
states: [x1, x2, x3, x4]
inputs: [u]
dynamics:
  x1: x2
  x2: -16000/300*x1 - 1000/300*x2 + 16000/300*x3 + 1000/300*x4 - 1600/300*(x1 - x3)**3 + 10000/300*u
  x3: x4
  x4: 16000/60*x1 + 1000/60*x2 - 206000/60*x3 - 1000/60*x4 + 1600/60*(x1 - x3)**3 - 10000/60*u
cost:
  q: 100*x1**2 + x2**2 + x3**2 + x4**2
  R: 1
initial_policy:
  u: 0
domain: [[-0.5, 0.5], [-10, 10], [-0.5, 0.5], [-10, 10]]
degrees: {value: 4, barrier: 2, safe_input: 3}
options: {max_iterations: 10, tolerance: 1.0e-4, monotone: 'off', eps_V: 1.0e-4}
simulate: {horizon: 5, initial_states: [[0.5, 0, 0, 0], [0, 10, 0, 0], [0, 0, 0.5, 0]]}
expect:
  status: certified
  tier: exact
  delta: 0
  note: iterate 0 certified on a compact invariant set only (global C2 has no interior); published int V not reached
  int_V_published: [11768.1, 9922.31, 8541.02, 6733.99, 4711.65, 3674.88, 3484.81, 3479.39, 3479.39, 3479.36]
