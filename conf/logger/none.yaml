# TorchRL logger backend: none (no log).
# Schema and ranges: pirl.agents.options.LoggerConfig.
backend: none
# send the learning curve's new rows to the logger every this many iterations
log_every: 10
