# BK gradient through an Ornstein–Uhlenbeck filter of correlation time tau: what the
# paper's BK numbers come from. Defaults and ranges: pirl.physics.config.BKColoredConfig.
defaults:
  - base_bk_colored
  - _self_
