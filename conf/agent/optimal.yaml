# The optimal linear control of white BK, a = P(t) s (flow=bk only).
defaults:
  - base_optimal
  - _self_
