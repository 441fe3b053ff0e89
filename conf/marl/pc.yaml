# Prescribed control at two gains, a_i = φ_∥ s̄ + φ_⊥ (s_i − s̄).
# Schema and ranges: pirl.agents.swarm.SwarmPCConfig.
defaults:
  - /marl_pc_schema@_here_
  - _self_

name: pc
# the gains [φ_∥, φ_⊥]; null: the stationary optimum's, φ*(β) and φ*(β + λ) of the flow's D̃
gains: null
