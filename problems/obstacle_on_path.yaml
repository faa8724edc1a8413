# yaml-language-server: $schema=../docs/problem.schema.json
# Our own design (not from the literature): safety and performance really conflict.
# A lightly damped oscillator with expensive control: x1' = x2, x2' = -x1 - 0.1 x1^3 + u, q = |x|^2, R = 4.
# The cheap (near-LQR, K = [0.118, 0.697]) controller lets the state swing round the origin: from the
# initial states near (1.5, 0) its path passes within 0.02-0.14 of the centre of the unsafe disk
# (x1 - 0.5)^2 + (x2 + 1.1)^2 <= 0.09 (radius 0.3), i.e. straight through it (checked by simulating the
# linear part, LQR cost about 7.0 from (1.5, 0)). The safe initial policy u0 = -3 x2 (overdamped) keeps
# x2 >= -0.45 but costs about 17.6 from (1.5, 0). Every safe policy must pay more than the unconstrained
# optimum from these states; the question is how much of the gap safepi closes with a certified policy.
# The initial set (a disk of radius 0.1 at (1.5, 0)) forces the safe set to hold those states.
name: obstacle_on_path
description: own design - unsafe disk on the optimal path from the initial states
states: [x1, x2]
inputs: [u]
dynamics:
  x1: x2
  x2: -x1 - 0.1*x1**3 + u
cost:
  q: x1**2 + x2**2
  R: 4
unsafe:
  - (x1 - 0.5)**2 + (x2 + 1.1)**2 <= 0.09
initial_set: (x1 - 1.5)**2 + x2**2 <= 0.01
initial_policy:
  u: -3*x2
domain: [[-1.6, 1.6], [-1.6, 1.6]]
degrees: {value: 4, barrier: 2, safe_input: 3}
options: {max_iterations: 10, tolerance: 1.0e-4}
simulate: {horizon: 30, initial_states: [[1.5, 0], [1.4, 0.1], [1.6, -0.1], [1.5, 0.05]]}
expect:
  status: certified
  delta: 0
  tier: exact
  iterations_min: 1
  J_ratio_max: 2.0      # the initial policy's J/J_opt is ~2.3: the safe policy must close the gap
