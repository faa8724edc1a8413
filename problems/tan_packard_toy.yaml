# yaml-language-server: $schema=../docs/problem.schema.json
# Nonlinear toy of Tan & Packard, as used for compatible CLF/CBF synthesis.
# Source: W. Tan & A. Packard, "Searching for control Lyapunov functions using sums of squares programming",
#   Allerton 2004; used by H. Dai et al. (hongkai-dai/compatible_clf_cbf, commit e5130612,
#   examples/nonlinear_toy/synthesize_demo.py: exclude set {x0 + 5 <= 0}).
# Data: dx0 = u, dx1 = -x0 + x0^3/6 - u (Taylor model of dx1 = -sin x0 - u); unsafe {x0 <= -5};
#   q = x0^2 + x1^2, R = 1 (the source has V_init = (x0^2 + x1^2)/0.01, no cost: ours). The source's
#   optional |u| <= 20 input bound is not modelled (safepi has no input bounds). No initial policy: LQR.
#   Omega = [-1, 1]^2 (ours). No published numbers (the source reports figures only).
# Tuning: gram_margin 1e-6 (default 1e-7): with the default, iterate 3's C4 Gram matrix failed exact
#   verification (pivot -2.6e-8) and the run stopped as failed. Slow steps: when the intervention is ~0 the
#   u_safe step is degenerate, Clarabel returns NumericalError and the SCS fallback runs 200000 iterations
#   (~10 s each).
name: tan_packard_toy
description: Tan & Packard nonlinear toy via compatible_clf_cbf - half-plane unsafe set
states: [x0, x1]
inputs: [u]
dynamics:
  x0: u
  x1: -x0 + x0**3/6 - u
cost:
  q: x0**2 + x1**2
  R: 1
unsafe:
  - x0 <= -5
domain: [[-1, 1], [-1, 1]]
degrees: {value: 4, barrier: 2, safe_input: 3}
options: {max_iterations: 10, tolerance: 1.0e-4, gram_margin: 1.0e-6}
simulate: {horizon: 15, initial_states: [[1, 1], [-1, 1], [-1, -1], [1, -1]]}
expect:
  status: certified
  delta: 0
  tier: exact
