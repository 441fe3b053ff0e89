# The authors' algorithm: one env, 3x32 ReLU actor, Adam lr 1e-5, one update per step.
defaults:
  - base_ap_paper
  - _self_
