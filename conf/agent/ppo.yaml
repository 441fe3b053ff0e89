# Clipped PPO (TorchRL `ClipPPOLoss`).
# Schema and ranges: pirl.agents.ppo.PPOAgentConfig.
defaults:
  - /agent_ppo_schema@_here_
  - _self_

name: ppo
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
# the clip range ε of the probability ratio
clip_epsilon: 0.2
# passes over each collected batch
epochs: 4
# minibatches per pass
minibatches: 4
