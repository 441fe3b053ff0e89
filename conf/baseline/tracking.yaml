# @package _global_
# The self-consistent calibrated physicist with the settings the report runs it with:
# `python -m pirl.train baseline=tracking baseline.phi=1.2`. Its φ follows the actor
# (`track`) and its D̃ the flow under that actor (`calibrate`); TD(0) advantages (with λ = 1
# tracking ends worse than the fixed physicist: issue 28), and a learning rate annealed
# linearly from 5e-3 to 0, so that the actor gets down from a high start (at a constant
# 1e-3 it is still falling when the budget ends) and settles at the end (at a constant 3e-3
# it wanders): docs/calibration.md. A `_global_` preset, composed after the loss and optim
# groups: a command-line `loss.lmbda=…` or `optim.lr=…` still wins. Schema:
# PhysicistBaselineConfig.
defaults:
  - physicist@baseline
  - _self_

baseline:
  track: true
  calibrate: true
loss:
  lmbda: 0.0
optim:
  lr: 0.005
  anneal_lr: true
