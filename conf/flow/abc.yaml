# Arnold–Beltrami–Childress flow, 3-D (A, B, C = 1, 0.7, 0.43). Defaults and ranges:
# pirl.physics.config.ABCConfig. D is the physicist's (D̃ = D (d+2)(d−1) = 1.0).
defaults:
  - base_abc
  - _self_
