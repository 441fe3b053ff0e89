# Adam.
# Schema and ranges: pirl.agents.options.OptimConfig.
# learning rate
lr: 0.003
# gradients are clipped to this global norm
max_grad_norm: 1.0
