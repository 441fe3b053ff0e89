# The training budget and checkpointing.
# Schema and ranges: pirl.agents.options.TrainConfig.
# the budget, in episodes' worth of env steps (T/Δ steps each)
episodes: 250
# rewrite checkpoint.pt (and curve.csv) every this many iterations
checkpoint_every: 10
# continue from the run directory's checkpoint.pt (give it: hydra.run.dir=<dir>): true (it
# must be there), auto (start from scratch where there is none) or false
resume: false
