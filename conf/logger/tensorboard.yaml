# TorchRL logger backend: tensorboard (pip install 'pirl[tensorboard]').
# Schema and ranges: pirl.agents.options.LoggerConfig.
backend: tensorboard
# send the learning curve's new rows to the logger every this many iterations
log_every: 10
