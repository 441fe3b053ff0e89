defaults:
  - base_train
  - _self_
