# @package _global_
# The self-consistent calibrated physicist with the settings the report runs it with:
# `python -m pirl.train baseline=tracking baseline.phi=1.2`. Its φ follows the actor
# (`track`) and its D̃ the flow under that actor (`calibrate`); TD(0) advantages (with λ = 1
# tracking ends worse than the fixed physicist: issue 28), and a learning rate annealed
# linearly from 5e-3 to 0, so that the actor gets down from a high start (at a constant
# 1e-3 it is still falling when the budget ends) and settles at the end (at a constant 3e-3
# it wanders). The actor also observes log|s| (`agent.actor.observe_separation`): where
# the closed form is only a model the best gain depends on the separation (ABC's cells
# have a finite size; colored BK's strain has a memory, which a large |s| betrays), and a
# gain φ(t) alone ends short of the best constant gain (docs/calibration.md). A `_global_`
# preset, composed after the agent, loss and optim groups: a command-line `loss.lmbda=…`
# or `optim.lr=…` still wins; it needs an agent with a learned actor (a2c, ppo, hybrid).
# Schema: PhysicistBaselineConfig.
defaults:
  - physicist@baseline
  - _self_

baseline:
  track: true
  calibrate: true
agent:
  actor:
    observe_separation: true
loss:
  lmbda: 0.0
optim:
  lr: 0.005
  anneal_lr: true
