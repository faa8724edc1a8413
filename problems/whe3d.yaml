# yaml-language-server: $schema=../docs/problem.schema.json
# WHE 3-D example: safe stabilization with four unsafe balls.
# Source: L. Wang, D. Han & M. Egerstedt, "Permissive barrier certificates for safe stabilization using
#   sum-of-squares", ACC 2018 (arXiv 1802.08917), Fig. 6 example, as reproduced by Wogwan/2d_test_demo
#   demo_2D/matlab_examples/fig6_3D (commit 7a16a9cf) and by Zhao et al. L-CSS 2023 (boranzhao/cbf-sos exp2).
# Data: dx1 = x2 - x3^2, dx2 = x3 - x1^2 + u1, dx3 = -x1 - 2 x2 - x3 + x2^3 + u2 (g = [0 0; 1 0; 0 1]);
#   unsafe balls as below. The paper synthesizes a permissive barrier for a given CLF (no cost); cost
#   q = |x|^2, R = I and Omega = [-1, 1]^3 are ours. No initial policy: the LQR of the linearization is used.
# Published safe set {h >= 0} (file above, c_opt = 13.0124):
#   h = 114.3555451 + 1.4686 x1 + 7.2121 x2 + 19.8479 x3 - 24.5412 x3^2 - 14.7734 x1^2 - 26.0129 x1 x2
#       - 15.5440 x1 x3 - 28.3492 x2^2 - 27.5651 x2 x3,
#   an ellipsoid x'Px - b'x <= c with volume (4 pi / 3) (c + b'P^-1 b / 4)^(3/2) / sqrt(det P) = 81.868
#   (P = -Hess(h)/2, eigenvalues 6.863, 13.551, 47.250; centre (-0.182, -0.019, 0.473); c + b'P^-1 b/4 = 118.845).
# Expectation: our certified safe set (quadratic h, as published) should not be smaller than 81.868.
name: whe3d
description: Wang, Han & Egerstedt 2018 3-D example - 2 inputs, four unsafe balls
states: [x1, x2, x3]
inputs: [u1, u2]
dynamics:
  x1: x2 - x3**2
  x2: x3 - x1**2 + u1
  x3: -x1 - 2*x2 - x3 + x2**3 + u2
cost:
  q: x1**2 + x2**2 + x3**2
  R: [[1, 0], [0, 1]]
unsafe:
  - (x1 - 2)**2 + (x2 - 1)**2 + (x3 - 2)**2 <= 1
  - (x1 + 1)**2 + (x2 + 2)**2 + (x3 + 1)**2 <= 1
  - x1**2 + x2**2 + (x3 - 6)**2 <= 9
  - x1**2 + x2**2 + (x3 + 5)**2 <= 9
domain: [[-1, 1], [-1, 1], [-1, 1]]
degrees: {value: 4, barrier: 2, safe_input: 3}
options: {max_iterations: 10, tolerance: 1.0e-4}
simulate: {horizon: 15, initial_states: [[1, 1, 1], [-0.5, 0.5, -0.5], [1, -1, 0.5], [0, 1, -1]]}
expect:
  status: certified
  delta: 0
  tier: exact
  safe_volume_published: 81.868
  safe_volume_min: 81.868
  iterations_min: 1
