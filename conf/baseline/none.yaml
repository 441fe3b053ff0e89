# A zero value: the advantage is the return-to-go (REINFORCE).
defaults:
  - base_none
  - _self_
