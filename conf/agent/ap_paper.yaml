# The authors' actor-physicist: one env per learner, actor 3×32 ReLU on the raw
# observation, Adam at `lr`, one update per env step over the episode so far, advantage r
# + V(s') − V(s) with the physicist at a fixed φ.
# Schema and ranges: pirl.agents.ap_paper.APPaperAgentConfig.
defaults:
  - /agent_ap_paper_schema@_here_
  - _self_

name: ap_paper
# the actor's hidden layers (ReLU)
hidden:
- 32
- 32
- 32
# Adam's learning rate
lr: 1.0e-05
# path of a checkpoint to load a learner from (`pirl.evaluate`)
checkpoint: null
# independent learners per physicist gain
learners: 1
# the physicists' gains, one group of `learners` learners each; null: [baseline.phi]
phis: null
