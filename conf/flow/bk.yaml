# White-in-time Batchelor–Kraichnan flow (the theory's flow). Defaults and ranges:
# pirl.physics.config.BKConfig. Set dim: 3 for 3-D.
defaults:
  - base_bk
  - _self_
