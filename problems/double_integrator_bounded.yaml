# yaml-language-server: $schema=../docs/problem.schema.json
# Double integrator with an actuator limit (issue 12): x1' = x2, x2' = u, |u| <= 1, unsafe x1 >= 2.
# Derived comparison (closed form): with |u| <= 1 the largest controlled invariant set is the braking-distance
#   set {x1 + max(x2, 0)^2 / 2 <= 2}: from x2 > 0 full braking u = -1 travels x2^2 / 2 before stopping.
#   Every certified safe set must lie inside it, and inside the set where the policy respects |u| <= 1 (C7).
#   Its area inside the domain [-3, 3]^2 is 15 + (15 - 27/6) = 25.5: an upper bound on any certified safe set there.
#   Measured (degree-2 h, quick and full profile): 4.936 (an ellipse; the LQR start and C7 keep it far from 25.5).
# No initial policy: LQR of the linearization (u = -x1 - sqrt(3) x2), which exceeds the bound far from the
#   origin: the safe set is limited by the bound (C7) as much as by the unsafe half-plane (C5).
name: double_integrator_bounded
description: Double integrator, |u| <= 1, unsafe x1 >= 2 (braking distance; certificate C7)
states: [x1, x2]
inputs: [u]
dynamics:
  x1: x2
  x2: u
cost:
  q: x1**2 + x2**2
  R: 1
unsafe:
  - x1 >= 2
input_bounds: {u: [-1, 1]}
domain: [[-3, 3], [-3, 3]]
degrees: {value: 4, barrier: 2, safe_input: 3}
options: {max_iterations: 3, tolerance: 1.0e-4}
simulate: {horizon: 15}
expect:
  status: certified
  delta: 0
  tier: exact
  safe_volume_min: 4.5
  note: "braking-distance set {x1 + max(x2,0)^2/2 <= 2} has area 25.5 in the domain (upper bound)"
