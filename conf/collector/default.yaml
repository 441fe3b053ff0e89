# `torchrl.collectors.Collector` over one batched env.
# Schema and ranges: pirl.agents.options.CollectorConfig.
num_envs: 64
# env steps per environment in each collected batch
rollout_steps: 10
# cut each env's first episode at a random step so that batches cover all times
desynchronize: true
