# yaml-language-server: $schema=../docs/problem.schema.json
# FOSSIL ctrl_stablesafe1: SecondOrder model with a box safe set.
# Source: oxford-oxcav/fossil (commit 10f1f071) experiments/benchmarks/models.py (SecondOrder,
#   SecondOrderLQR) and the ctrl_stablesafe1 benchmark: XD = [-1.5, 1.5]^2, safe XS = [-1, 1]^2,
#   XU = complement of XS, XI = [-0.5, 0.5]^2. LQR baseline K = [1.0, 1.73] (Q = I, R = 1).
# Data: dx = y - x^3, dy = u; q = x^2 + y^2, R = 1 (the LQR weights), u0 = -x - 1.73 y.
#   The complement of the box is the union of four half-planes, one unsafe set each; the initial set is the
#   box [-0.5, 0.5]^2 (an intersection). Omega = [-1, 1]^2 (= XS). FOSSIL certificates are neural: no
#   published numbers to compare with.
name: second_order_box
description: FOSSIL ctrl_stablesafe1 - stay in the box [-1,1]^2 from [-0.5,0.5]^2
states: [x, y]
inputs: [u]
dynamics:
  x: y - x**3
  y: u
cost:
  q: x**2 + y**2
  R: 1
unsafe:
  - x >= 1
  - x <= -1
  - y >= 1
  - y <= -1
initial_set: [x <= 0.5, x >= -0.5, y <= 0.5, y >= -0.5]
initial_policy:
  u: -1.0*x - 1.73*y
domain: [[-1, 1], [-1, 1]]
degrees: {value: 4, barrier: 2, safe_input: 3}
options: {max_iterations: 10, tolerance: 1.0e-4}
simulate: {horizon: 15, initial_states: [[0.5, 0.5], [-0.5, 0.5], [0.5, -0.5], [-0.5, -0.5]]}
# Outcome here: the largest Lyapunov level that avoids the half-planes does not contain X0's corners; safepi
#   grows the invariant ellipse (C4, C5 only) until it holds X0, then certifies C6 with the S-procedure on
#   the box's pairwise products (x - 0.5)(x + 0.5) etc. The LQR baseline is already LQR-optimal for the
#   linearization, so int V barely moves (4.6227 -> 4.6227).
expect:
  status: certified
  delta: 0
  tier: exact
