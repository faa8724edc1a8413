# yaml-language-server: $schema=../docs/problem.schema.json
# Example 1 of the seed paper (../shared/paper.md, Section II.D) exactly as printed: input columns and initial
# policy as printed. Its closed loop is unstable (eigenvalues -3.31 and +7.28, DESIGN.md section 7), so the
# printed policy cannot be certified; `mode: auto-if-needed` replaces it by a policy synthesized by SOS (the
# paper's own step, its reference [30]) and says so in a note. The printed input columns are those of
# problems/example1.yaml with u1 and u2 swapped, and R = 0.05 I is symmetric under the swap: the final int V
# agrees with example1.yaml's (1.619 against 1.620, measured).
name: example1_printed
description: Seed paper Example 1 as printed (unstable initial policy), with auto-if-needed
states: [x1, x2]
inputs: [u1, u2]
dynamics:
  x1: x2 + 0.6*x2**2 + 0.4*u2
  x2: -x1 + x2 + x1**2*x2 + 0.6*u1 + 0.4*u2
cost:
  q: x1**2 + x2**2
  R: [[0.05, 0], [0, 0.05]]
unsafe:
  - (x1 + 2)**2 + (x2 + 2)**2 <= 0.5
  - (x1 + 3)**2 + (x2 - 1.5)**2 <= 0.5
  - (x1 - 3)**2 + (x2 - 1)**2 <= 0.5
initial_set: x1**2 + x2**2 <= 0.25
initial_policy:
  u1: 8.316*x1 + 11.295*x2
  u2: -8.2*x1 - 1.331*x2
  mode: auto-if-needed
domain: [[-1, 1], [-1, 1]]
degrees: {value: 4, barrier: 2, safe_input: 3}
options: {K_delta: 100, max_iterations: 20, tolerance: 1.0e-4}
simulate: {horizon: 20, initial_states: [[1, 1], [-1, -1], [1, -1], [-1, 1]]}
expect:
  status: certified
  delta: 0
  tier: exact
  int_V_max: 1.63
  note: printed policy unstable; replaced by an SOS-synthesized initial policy (auto-if-needed)
  quick: {int_V_max: 1.7}
