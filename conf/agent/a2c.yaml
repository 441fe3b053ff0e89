# Advantage actor-critic; with baseline=physicist this is the actor-physicist.
defaults:
  - base_a2c
  - _self_
