# Trained actor, falling back to fixed-phi control while the mean physicist advantage is low.
defaults:
  - base_hybrid
  - _self_
