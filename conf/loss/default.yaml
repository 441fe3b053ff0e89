# Value estimator and loss weights. An option that the run's agent and baseline do not
# read must stay at its default (:func:`pirl.agents.check_run` says which).
# Schema and ranges: pirl.agents.options.LossConfig.
# discount per env step; null is e^{−νΔ}. The default 1 optimises the paper's metric, the
# undiscounted sum of the (internally discounted) step rewards.
gamma: 1.0
# GAE λ (0 is TD(0), the one-step improvement of the physicist's policy; 1, the default,
# is the Monte-Carlo return over the collected batch, the value bootstrapping only at its
# end)
lmbda: 1.0
# weight of the policy's entropy bonus (0: none)
entropy_coeff: 0.0
# standardise each minibatch's advantage (ClipPPOLoss's option: agent=ppo only)
normalize_advantage: false
# divide the advantage by |s|² (a scale-free advantage: each state weighs the same whatever
# its separation; a2c, ppo, hybrid)
relative_advantage: false
