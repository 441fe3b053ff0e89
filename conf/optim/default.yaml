defaults:
  - base_optim
  - _self_
