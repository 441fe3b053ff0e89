# Multi-agent clipped PPO: a shared MultiAgentMLP actor, TorchRL's ClipPPOLoss on the group's keys.
# Schema and ranges: pirl.agents.swarm_ppo.SwarmPPOConfig.
defaults:
  - /marl_ppo_schema@_here_
  - _self_

name: ppo
# the advantage's value: physicist (the swarm's closed form at `gains`, fixed) or critic (learned)
value: physicist
# the critic sees every swimmer's input (MAPPO) rather than its own (IPPO); value=critic only
centralised: false
# the physicist's gains [φ_∥, φ_⊥] and the actor's initial ones; null: the stationary optimum's
gains: null
# the physicist's gains follow the actor's mean gains after each update (value=physicist)
track: false
# each swimmer's advantage the swarm's mean: the gradient of the swimmers' mean cost (the
# team optimum's objective), not of each one's own
team_advantage: false
actor:
  hidden:
  - 16
  activation: tanh
  # also feed the swimmer's observation (vector actions always do); without it the gains
  # are a function of the time to go, the form of the optimum φ_∥(t), φ_⊥(t)
  observe_separation: false
  # the standard deviation of each gain at the start (the scale is fixed)
  init_std: 0.3
critic:
  hidden:
  - 64
  - 64
  # weight of the critic's loss
  coeff: 1.0
# the clip range ε of the probability ratio
clip_epsilon: 0.2
# passes over each collected batch
epochs: 4
# minibatches per pass
minibatches: 4
