# TorchRL logger backend: wandb (pip install 'pirl[wandb]').
# Schema and ranges: pirl.agents.options.LoggerConfig.
backend: wandb
# send the learning curve's new rows to the logger every this many iterations
log_every: 10
