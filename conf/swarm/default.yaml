# M swimmers after one passive target in one flow realisation.
# Schema and ranges: pirl.physics.swarm.SwarmConfig.
defaults:
  - /swarm_default_schema@_here_
  - _self_

# the number of swimmers M.
swimmers: 4
# the weight λ of the cohesion term |s_i − s̄|² in each swimmer's cost.
cohesion: 0.0
# the share f of the separation diffusivity the target carries (common to every s_i).
target_noise: 0.5
# each swimmer also observes the swarm's mean separation s̄.
observe_mean: false
# each swimmer also observes its k nearest swimmers' relative positions.
neighbours: 0
