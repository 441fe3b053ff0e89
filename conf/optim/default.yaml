# Adam.
# Schema and ranges: pirl.agents.options.OptimConfig.
# learning rate
lr: 0.003
# gradients are clipped to this global norm
max_grad_norm: 1.0
# decay the learning rate linearly towards 0 over the run (TorchRL's `anneal_lr`)
anneal_lr: false
