# Batchelor–Kraichnan gradient through an Ornstein–Uhlenbeck filter of time τ.
# Schema and ranges: pirl.physics.flows.bk_colored.BKColoredConfig.
defaults:
  - /flow_bk_colored_schema@_here_
  - _self_

name: bk_colored
# space dimension d.
dim: 2
# environment step Δ.
delta: 0.05
# Euler–Maruyama substep; Δ must be a multiple of it.
dt: 0.005
# episode length T.
horizon: 10.0
# weight β of |s|² in the cost.
beta: 0.1
# diffusivity κ of the separation noise.
kappa: 0.001
# strength of the Batchelor–Kraichnan gradient (for ABC: the D the physicist uses, D̃ = D
# (d+2)(d−1)).
D: 0.1
# discount rate ν; the per-step discount is γ = e^{−νΔ}.
nu: 0.99
# length of the initial separation (random direction).
s0: 0.6283185307179586
# an episode is cut (truncated) when |s| exceeds it.
max_separation: 100.0
# `gain` (scalar φ, force φ s) or `vector` (force in R^d).
action_mode: gain
# observation parts, from `separation` and `relative_velocity`, in that order (the
# physicist and the policies read s from the first d components).
observe:
- separation
# correlation time τ of the Ornstein–Uhlenbeck filter of the gradient
tau: 1.0
