# yaml-language-server: $schema=../docs/problem.schema.json
# Prajna's classic 2-D barrier example (autonomous: safety verification only, no input, no cost).
# Source: S. Prajna & A. Jadbabaie, "Safety verification of hybrid systems using barrier certificates",
#   HSCC 2004 (and Prajna, Jadbabaie & Pappas, IEEE TAC 2007). Dynamics and sets agree exactly in
#   EcstasyH/Interpolation Benchmarks/barrier-1.jl (commit f9407af), jump-dev/SumOfSquares.jl
#   docs/src/tutorials/Systems and Control/barrier_certificate.jl (G. Hall, 2019, B of degree 0..4) and
#   FOSSIL models.Barr3.
# Data: dx1 = x2, dx2 = -x1 + x1^3/3 - x2; X0 = {(x1-1.5)^2 + x2^2 <= 0.25}; Xu = {(x1+1)^2 + (x2+1)^2 <= 0.16}.
# Published: a quartic barrier (degree 4) [from memory of the paper, not re-read]; a third-party degree-2
#   B (EcstasyH Results/necessary/barrier-1.txt) satisfies only a relaxed (level-set) condition.
# Note: X0 reaches x1 = 2 beyond the saddles (+-sqrt(3), 0), so no bounded invariant set contains it:
#   {h >= 0} must be unbounded (Prajna's global form, Z = 0, h non-decreasing along trajectories).
# Omega = [-3, 3]^2 (our choice: it covers X0, Xu and the saddles; it weighs the set enlargement only).
name: prajna2d
description: Prajna & Jadbabaie 2004 - autonomous barrier certificate, degree 4
states: [x1, x2]
inputs: []
dynamics:
  x1: x2
  x2: -x1 + x1**3/3 - x2
initial_set: (x1 - 1.5)**2 + x2**2 <= 0.25
unsafe:
  - (x1 + 1)**2 + (x2 + 1)**2 <= 0.16
domain: [[-3, 3], [-3, 3]]
degrees: {value: 2, barrier: 4}
simulate: {horizon: 10, initial_states: [[1.5, 0], [1.2, 0.3], [1.8, -0.2]]}
# Outcome here: certified at degree 4 and verified exactly. X0 reaches past the saddle (sqrt(3), 0), so no
#   Lyapunov sublevel set of the linearization contains it; the global form (Z = 0) has no interior (dh/dx f
#   vanishes at the three equilibria). A constant-Z seed (Z = 1: dh/dt >= -h, as peers publish) is strictly
#   feasible and certifies {h >= 0} (unbounded) exactly.
expect:
  status: certified
  tier: exact
  barrier_degree_published: 4
