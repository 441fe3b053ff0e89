# An MLP critic (TorchRL `ValueOperator`) trained by the loss.
# Schema and ranges: pirl.agents.baselines.CriticBaselineConfig.
defaults:
  - /baseline_critic_schema@_here_
  - _self_

name: critic
# the critic's hidden layers (tanh)
hidden:
- 64
- 64
# weight of the critic's loss
coeff: 1.0
