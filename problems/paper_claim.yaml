# yaml-language-server: $schema=../docs/problem.schema.json
# The published result of the seed paper's Example 1, as a claim for `safepi verify problems/paper_claim.yaml`.
# Source: ../shared/paper.md, Section II.D ("Simulation results", Example 1): the final policy u^{1*}(x) and the
# barrier h(x) of the printed safe set {h >= 0}, copied digit for digit as printed.
# Dynamics, cost and unsafe disks as read consistently in DESIGN.md section 7 (the same as problems/example1.yaml;
# see its header for the corrections of the printed input columns).
# Expected outcome: REFUTED. The printed h is positive inside unsafe disk 1: h(-2, -2) = 0.4516 > 0 at its centre,
# so {h >= 0} does not avoid the unsafe set (no C5 certificate exists, and a counterexample is printed; exit 1).
name: paper_claim
description: Seed paper Example 1 - the printed final policy and barrier, checked as a claim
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
domain: [[-1, 1], [-1, 1]]
degrees: {value: 4, barrier: 2, safe_input: 3}
simulate: {horizon: 20}
claim:
  policy:
    u1: >-
      -0.00427*x1**3 - 0.000728*x1**2*x2 + 0.071*x1**2 - 0.121*x1*x2**2 + 0.0428*x1*x2 - 0.166*x1
      - 0.0362*x2**3 - 0.0535*x2**2 - 1.931*x2
    u2: >-
      -0.00549*x1**3 - 0.00891*x1**2*x2 - 0.086*x1**2 + 0.0049*x1*x2**2 - 0.1079*x1*x2 - 1.556*x1
      - 0.0387*x2**3 - 0.0496*x2**2 - 2.777*x2
  barrier: 0.588 - 0.066*x1**2 - 0.0476*x1 - 0.121*x2 - 0.0274*x1*x2 - 0.025*x2**2
expect: {verify: refuted, counterexample_set: 0}
