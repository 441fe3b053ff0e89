# The optimal linear control of white BK, a = P(t) s (Riccati).
# Schema and ranges: pirl.agents.optimal.OptimalAgentConfig.
defaults:
  - /agent_optimal_schema@_here_
  - _self_

name: optimal
