# The BK closed form V_phi at a fixed phi (null: the flow phi*); dtilde: null | <number> | auto.
defaults:
  - base_physicist
  - _self_
