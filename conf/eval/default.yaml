# How a policy is evaluated.
# Schema and ranges: pirl.agents.options.EvalConfig.
episodes: 1000
# environments stepped at once (episodes are run in batches of this size).
num_envs: 1000
# act with the policy's deterministic action (the mode), not a sample
deterministic: true
# after training, also evaluate prescribed control at the run's gain on the same episodes
# (eval.json's `reference`, the learning curve's reference line)
reference: true
