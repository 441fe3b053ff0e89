# The authors' actor-physicist, their published update: one env per learner, their actor
# (4 hidden ReLU layers of 32 on the raw observation, mean and log-std each 5·tanh(·/5), an
# unsquashed Normal sample clipped to ±5), Adam at `lr`, one update per env step over the
# episode so far with their cross-term loss, advantage r + V(s') − V(s) with the physicist
# at a fixed φ.
# Schema and ranges: pirl.agents.ap_paper.APPaperAgentConfig.
defaults:
  - /agent_ap_paper_schema@_here_
  - _self_

name: ap_paper
# the actor's hidden layers (ReLU); theirs: 4 of 32 (their num_layers = 3 counts those after the first)
hidden:
- 32
- 32
- 32
- 32
# Adam's learning rate
lr: 1.0e-05
# true: their code's loss (every action scored under every state's Normal); false: the paper's diagonal
cross_terms: true
# path of a checkpoint to load a learner from (`pirl.evaluate`)
checkpoint: null
# independent learners per physicist gain
learners: 1
# the physicists' gains, one group of `learners` learners each; null: [baseline.phi]
phis: null
