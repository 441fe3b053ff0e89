# Prescribed control a = phi s; phi: null takes the flow's phi*.
defaults:
  - base_pc
  - _self_
