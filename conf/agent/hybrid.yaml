# The trained actor with a fallback to fixed-φ control while the mean physicist advantage
# over the last `window` steps is below `threshold`.
# Schema and ranges: pirl.agents.hybrid.HybridAgentConfig.
defaults:
  - /agent_hybrid_schema@_here_
  - _self_

name: hybrid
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
# the n of "the mean advantage over the last n steps"
window: 10
# fall back while that mean is below it: a number, or `auto`, μ_n − z σ_n of that mean under
# prescribed control at φ
threshold: 0.0
# with `threshold=auto`, how many of prescribed control's standard deviations σ_n below its
# mean μ_n the actor's window mean may fall before the fallback acts; null: the threshold
# below which prescribed control's window mean falls somewhere in a share alpha of its
# episodes (the alpha quantile of each episode's lowest window mean), so that an actor as
# good as prescribed control falls back in a share alpha of its episodes
z: null
alpha: 0.05
# fallback gain; null is the baseline's φ
phi: null
