# The BK closed form V_φ at a fixed φ (null: the flow's φ*). `dtilde`: `auto` (default) is
# 2λ̄₁(1 + 2/d) from the flow's own finite-time Lyapunov exponent (cached in the run
# directory; 0.29 on bk_colored, 0.45 on abc), null the flow's D(d+2)(d−1) (the paper's
# choice: 0.4 and 1.0), a number is taken as given.
# Schema and ranges: pirl.agents.baselines.PhysicistBaselineConfig.
defaults:
  - /baseline_physicist_schema@_here_
  - _self_

name: physicist
# the prescribed gain φ the physicist values (null: the flow's φ*)
phi: null
# D̃: auto (the flow's Lyapunov estimate), null (D(d+2)(d−1)) or a number
dtilde: auto
# where `dtilde=auto` caches its estimate (null: the run directory); a sweep that shares
# one directory estimates D̃ once per flow and seed
cache_dir: null
