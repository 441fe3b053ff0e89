# An MLP critic trained by the loss (A2C / PPO as usual).
defaults:
  - base_critic
  - _self_
