# yaml-language-server: $schema=../docs/problem.schema.json
# Grid-forming power converter (3 states, 2 inputs), state-dependent input matrix.
# Source: M. Schneeberger, S. Mastellone & F. Dorfler, "Advanced safety filter based on SOS control barrier
#   and Lyapunov functions"; data as in hongkai-dai/compatible_clf_cbf (commit e5130612),
#   examples/power_converter: f = [-0.05 x0 - 57.9 x1 + 0.00919 x2; 1710 x0 + 314 x2; -0.271 x0 - 314 x1],
#   g = [[0.05 - 57.9 x1, -57.9 x2], [1710 + 1710 x0, 0], [0, 1710 + 1710 x0]];
#   safe ("within") set x0 <= 0.2, x0 >= -0.8, (x1 - 0.001)^2 + x2^2 <= 1.2^2: its complement is three unsafe
#   sets. The source's V_init comes from LQR with Q = I3, R = I2: we take q = |x|^2, R = I and no initial
#   policy (LQR of the linearization). No published numbers (figures only).
# Scaling (time only): the time unit is 1 ms, tau = 1000 t, so the dynamics are (f + g u)/1000 (rates up to
#   1.71 per unit time instead of 1710). With q and R unchanged per unit of tau, the value function is
#   1000 x the value per second and the policy is the same feedback law. States are not scaled (they
#   already are per-unit quantities of order 1).
# Omega = [-0.2, 0.2] x [-0.5, 0.5] x [-0.5, 0.5] (ours, inside the safe set).
name: power_converter
description: Schneeberger-Mastellone-Dorfler power converter via compatible_clf_cbf - robustness case
states: [x0, x1, x2]
inputs: [u0, u1]
dynamics:
  x0: (-0.05*x0 - 57.9*x1 + 0.00919*x2 + (0.05 - 57.9*x1)*u0 - 57.9*x2*u1)/1000
  x1: (1710*x0 + 314*x2 + (1710 + 1710*x0)*u0)/1000
  x2: (-0.271*x0 - 314*x1 + (1710 + 1710*x0)*u1)/1000
cost:
  q: x0**2 + x1**2 + x2**2
  R: [[1, 0], [0, 1]]
unsafe:
  - x0 >= 0.2
  - x0 <= -0.8
  - (x1 - 0.001)**2 + x2**2 >= 1.44
domain: [[-0.2, 0.2], [-0.5, 0.5], [-0.5, 0.5]]
degrees: {value: 4, barrier: 2, safe_input: 3}
options: {max_iterations: 10, tolerance: 1.0e-4}
simulate: {horizon: 20, initial_states: [[0.15, 0.5, 0.5], [-0.5, -0.5, 0.5], [0.1, 0.8, -0.3]]}
# Outcome here: certified from the LQR policy. With g affine in x the closed loop is quadratic; safepi rounds
#   deg Z up so that C4 has even degree (an odd top degree would have to cancel exactly).
expect:
  status: certified
  delta: 0
  tier: exact
