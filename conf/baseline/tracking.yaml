# @package _global_
# The self-consistent calibrated physicist with the settings the report runs it with:
# `python -m pirl.train baseline=tracking baseline.phi=1.2`. Its φ follows the actor
# (`track`) and its D̃ the flow under that actor (`calibrate`); TD(0) advantages at a lower
# learning rate (with λ = 1 and lr 3e-3 tracking ends worse than the fixed physicist:
# issue 28). A `_global_` preset, composed after the loss and optim groups: a command-line
# `loss.lmbda=…` or `optim.lr=…` still wins. Schema: PhysicistBaselineConfig.
defaults:
  - physicist@baseline
  - _self_

baseline:
  track: true
  calibrate: true
loss:
  lmbda: 0.0
optim:
  lr: 0.001
