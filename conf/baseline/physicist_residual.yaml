# The physicist V_φ at a fixed φ (`phi`, `dtilde` as `baseline=physicist`'s) plus a learned
# residual f_θ, an MLP over log(|s|/s₀) and (T − t)/T whose last layer starts at zero,
# trained by the loss's critic term.
# Schema and ranges: pirl.agents.baseline_residual.PhysicistResidualBaselineConfig.
defaults:
  - /baseline_physicist_residual_schema@_here_
  - _self_

name: physicist_residual
# the prescribed gain φ ≥ 0 the physicist values (null: the flow's φ*)
phi: null
# D̃: auto (the flow's Lyapunov estimate), null (D(d+2)(d−1)) or a number
dtilde: auto
# where `dtilde=auto` caches its estimate (null: the run directory)
cache_dir: null
# must stay false: the residual is learned for the physicist at one φ
track: false
# read with `track` only
track_rate: 1.0
track_margin: 0.05
# must stay false: the residual is learned for the physicist's one D̃
calibrate: false
# read with `calibrate` only
calibrate_kappa: false
calibrate_rate: 0.1
calibrate_target: td1
# the residual's hidden layers
hidden:
- 32
- 32
# the residual's activation
activation: tanh
# weight of the critic's loss (the residual's TD error)
coeff: 1.0
# σ of f_θ = σ·MLP_θ, in units of the value: how fast Adam can move the residual
scale: 0.01
