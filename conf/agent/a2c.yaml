# Advantage actor-critic (TorchRL `A2CLoss`); `baseline` picks the critic.
# Schema and ranges: pirl.agents.a2c.A2CAgentConfig.
defaults:
  - /agent_a2c_schema@_here_
  - _self_

name: a2c
actor:
  hidden:
  - 8
  activation: tanh
  # also feed the time to go (T − t)/T
  observe_time: true
  # feed log|s| (gain mode); without it the gain is φ(t), the form of BK's optimum P(t)
  observe_separation: false
  # feed the raw observation instead of the scale-free features (the paper's actor)
  raw_inputs: false
  # initial mean gain; null starts at the baseline's φ (or φ* without a physicist)
  init_gain: null
  # initial standard deviation of the gain
  init_std: 0.3
  # learn the exploration scale per state (false: fixed at init_std)
  learn_scale: false
# path of a checkpoint to load the actor from (`pirl.evaluate`)
checkpoint: null
# gradient steps on each collected batch
updates_per_batch: 1
