# TorchRL logger backend: csv (the default: CSV files under <run dir>/train/).
# Schema and ranges: pirl.agents.options.LoggerConfig.
backend: csv
# send the learning curve's new rows to the logger every this many iterations
log_every: 10
