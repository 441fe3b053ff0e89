# Clipped PPO; baseline=physicist gives PPO with the physicist as critic.
defaults:
  - base_ppo
  - _self_
