# The team optimum of white BK: φ_∥(t) = P(t; β), φ_⊥(t) = P(t; β + λ) (Riccati).
# Schema and ranges: pirl.agents.swarm.SwarmOptimalConfig.
defaults:
  - /marl_optimal_schema@_here_
  - _self_

name: optimal
