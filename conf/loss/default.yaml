defaults:
  - base_loss
  - _self_
