# A zero value: the advantage is the return-to-go (REINFORCE).
# Schema and ranges: pirl.agents.baselines.NoBaselineConfig.
defaults:
  - /baseline_none_schema@_here_
  - _self_

name: none
