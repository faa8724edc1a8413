# yaml-language-server: $schema=../docs/problem.schema.json
# Example 1 of the seed paper (../shared/paper.md, Section II.D), read as DESIGN.md section 7 reads it.
# Corrections against the printed text, and why:
#  - input columns: printed `x1' = ... + 0.4 u2`, `x2' = ... + 0.6 u1 + 0.4 u2`; with the printed policy that
#    closed loop has eigenvalues -3.31 and +7.28 (unstable). The reading below (u1 and u2 as in DESIGN.md 7)
#    stabilizes and reproduces the printed V^1.
#  - the printed policy u^1 = K0 x is a feedback u = -K0 x with K0 = [[8.316, 11.295], [-8.2, -1.331]].
#  - R is not printed; R = 0.05 I fits the printed V^1 to about 0.1% (0.053, 0.059 on the diagonal fit best).
#  - the printed barrier h is positive at the centre (-2, -2) of unsafe disk 1: it is not a certificate
#    (see problems/paper_claim.yaml, which `safepi verify` refutes).
name: example1
description: Seed paper Example 1 - 2 states, 2 inputs, three unsafe disks
states: [x1, x2]
inputs: [u1, u2]
dynamics:
  x1: x2 + 0.6*x2**2 + 0.4*u1
  x2: -x1 + x2 + x1**2*x2 + 0.4*u1 + 0.6*u2
cost:
  q: x1**2 + x2**2
  R: [[0.05, 0], [0, 0.05]]
unsafe:
  - (x1 + 2)**2 + (x2 + 2)**2 <= 0.5
  - (x1 + 3)**2 + (x2 - 1.5)**2 <= 0.5
  - (x1 - 3)**2 + (x2 - 1)**2 <= 0.5
initial_set: x1**2 + x2**2 <= 0.25
initial_policy:
  u1: -8.316*x1 - 11.295*x2
  u2: 8.2*x1 + 1.331*x2
domain: [[-1, 1], [-1, 1]]
degrees: {value: 4, barrier: 2, safe_input: 3}
options: {K_delta: 100, max_iterations: 20, tolerance: 1.0e-4}
simulate: {horizon: 20, initial_states: [[1, 1], [-1, -1], [1, -1], [-1, 1]]}
expect: {status: certified, delta: 0, tier: exact}
