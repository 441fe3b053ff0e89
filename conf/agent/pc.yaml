# Prescribed control a = φ s at a fixed gain (`phi: null` is the flow's φ*).
# Schema and ranges: pirl.agents.pc.PrescribedAgentConfig.
defaults:
  - /agent_pc_schema@_here_
  - _self_

name: pc
# the gain φ (null: the flow's φ*)
phi: null
