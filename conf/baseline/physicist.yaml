# The BK closed form V_φ at a fixed φ (null: the flow's φ*), or following the actor's gain
# (`track`). `dtilde`: `auto` (default) is 2λ̄₁(1 + 2/d) from the flow's own finite-time
# Lyapunov exponent (cached in the run directory; 0.29 on bk_colored, 0.45 on abc), null the
# flow's D(d+2)(d−1) (the paper's choice: 0.4 and 1.0), a number is taken as given.
# Schema and ranges: pirl.agents.baselines.PhysicistBaselineConfig.
defaults:
  - /baseline_physicist_schema@_here_
  - _self_

name: physicist
# the prescribed gain φ ≥ 0 the physicist values (null: the flow's φ*); with `track`,
# where the physicist and the actor start
phi: null
# D̃: auto (the flow's Lyapunov estimate), null (D(d+2)(d−1)) or a number
dtilde: auto
# where `dtilde=auto` caches its estimate (null: the run directory); a sweep that shares
# one directory estimates D̃ once per flow and seed
cache_dir: null
# the self-consistent physicist: after each update its φ moves to the actor's mean
# deterministic gain over the batch's states (the critic of the current policy); `phi` is
# then where the physicist and the actor start
track: false
# with `track`, the share of the way to the actor's mean gain moved per update (1: all)
track_rate: 1.0
# with `track`, the tracked φ stays this far above the bound of a value that stays bounded
# as T grows, 2φ + ν > D̃ (ν the physicist's discount rate), and at most 5
track_margin: 0.05
# the calibrated physicist: after each update its D̃ moves toward the least-squares fit of
# the closed form to the batch's value targets (D̃ then starts at `dtilde`)
calibrate: false
# with `calibrate`, fit the effective noise κ in C as well as D̃
calibrate_kappa: false
# with `calibrate`, the share of the way to the batch's fit moved per update (1: all)
calibrate_rate: 0.1
# with `calibrate`, the fit's targets: td1 (the batch's discounted returns-to-go,
# bootstrapped with V where the batch cuts an episode) or td0 (r + γV(s'))
calibrate_target: td1
