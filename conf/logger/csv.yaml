defaults:
  - base_logger
  - _self_
