# The paper's Table II and figures, with our agents beside the authors'.
defaults:
  - base_experiment
  - _self_

name: paper
# Table II of the paper (Calascibetta et al.): return_paper of prescribed control (PC)
# and of their actor-physicist (AP) trained with the physicist at phi.
rows:
  - {flow: bk_colored, phi: 0.3, paper_pc: -0.21477, paper_ap: -0.18348}
  - {flow: bk_colored, phi: 0.574, paper_pc: -0.17589, paper_ap: -0.18143}
  - {flow: bk_colored, phi: 0.9, paper_pc: -0.21680, paper_ap: -0.18953}
  - {flow: bk_colored, phi: 1.2, paper_pc: -0.26607, paper_ap: -0.17662}
  - {flow: abc, phi: 0.6, paper_pc: -0.40784, paper_ap: -0.34884}
  - {flow: abc, phi: 1.1, paper_pc: -0.32381, paper_ap: -0.36321}
  - {flow: abc, phi: 1.6, paper_pc: -0.40041, paper_ap: -0.31272}
  - {flow: abc, phi: 2.1, paper_pc: -0.49141, paper_ap: -0.34564}
# One Table II column per method, in this order: a Hydra multirun of pirl.<entry>
# over flow x phi x seed; `phi_key` is the key the row's phi sets, `extra_phis` more
# gains per flow (PC: a sweep for the best constant gain). `checkpoint_from` evaluates
# that method's trained actors (agent.checkpoint of the same flow, phi and seed).
# `table`: table2 (a column, the default), references, or regret (the regret table:
# white BK under the discounted objective, against `regret_against`).
methods:
  pc:
    label: PC
    entry: evaluate
    overrides: [agent=pc]
    phi_key: agent.phi
    extra_phis: {bk_colored: [0.4, 0.45, 0.5, 0.55, 0.65], abc: [0.8, 0.9, 1.0, 1.2, 1.4]}
  ap: {label: actor-physicist, entry: train, overrides: [agent=a2c, baseline=physicist], phi_key: baseline.phi}
  # the self-consistent physicist: baseline=tracking without its calibration (the TD(0)
  # advantage, all critic, at the preset's annealed learning rate), and with the a2c
  # defaults (lambda = 1, lr 3e-3)
  ap_track:
    label: actor-physicist (tracking, TD(0))
    entry: train
    overrides: [agent=a2c, baseline=tracking, baseline.calibrate=false]
    phi_key: baseline.phi
  ap_track_mc:
    label: actor-physicist (tracking, λ = 1)
    entry: train
    overrides: [agent=a2c, baseline=physicist, baseline.track=true]
    phi_key: baseline.phi
  # the calibrated self-consistent physicist: phi follows the actor, D̃ the flow under it,
  # and the actor's gain is φ(t, log|s|) (the preset's)
  ap_calib: {label: actor-physicist (calibrated), entry: train, overrides: [agent=a2c, baseline=tracking], phi_key: baseline.phi}
  ap_paper: {label: ap_paper, entry: train, overrides: [agent=ap_paper, baseline=physicist], learners: true}
  a2c: {label: A2C (critic), entry: train, overrides: [agent=a2c, baseline=critic], phi_key: agent.actor.init_gain}
  ppo: {label: PPO (critic), entry: train, overrides: [agent=ppo, baseline=critic], phi_key: agent.actor.init_gain}
  ppo_physicist: {label: PPO-physicist, entry: train, overrides: [agent=ppo, baseline=physicist], phi_key: baseline.phi}
  # the physicist plus a learned residual V_phi + f_theta, f_theta trained on the same GAE targets
  ap_resid: {label: actor-physicist (residual), entry: train, overrides: [agent=a2c, baseline=physicist_residual], phi_key: baseline.phi}
  hybrid: {label: hybrid, entry: evaluate, overrides: [agent=hybrid], phi_key: baseline.phi, checkpoint_from: ap}
  # the paper's second open question: the hybrid's threshold on principle, from prescribed
  # control's own window means of the advantage: the fallback acts in 5% of the episodes of
  # an actor as good as PC
  hybrid_auto:
    label: hybrid (auto threshold)
    entry: evaluate
    overrides: [agent=hybrid, agent.threshold=auto]
    phi_key: baseline.phi
    checkpoint_from: ap
  # the paper's first open question: the actor-physicist with a wider state, the relative
  # velocity u of the pair (its features s·u/|s|² and |u|/|s|) beside log|s|, without and
  # with the time to go (the actor-physicist above observes the time only: a = φ(t) s)
  ap_su:
    label: AP (s, u)
    entry: train
    overrides:
      - agent=a2c
      - baseline=physicist
      - flow.observe=[separation,relative_velocity]
      - agent.actor.observe_separation=true
      - agent.actor.observe_time=false
    phi_key: baseline.phi
  ap_sut:
    label: AP (s, u, t)
    entry: train
    overrides:
      - agent=a2c
      - baseline=physicist
      - flow.observe=[separation,relative_velocity]
      - agent.actor.observe_separation=true
      - agent.actor.observe_time=true
    phi_key: baseline.phi
  # the regret table: white BK (d = 2, 3) trained and scored under the discounted objective
  optimal: {label: "optimal a = P(t)s (Riccati)", entry: evaluate, overrides: [agent=optimal], flows: [bk, bk_d3], table: regret}
  r_pc: {label: "PC at φ*", entry: evaluate, overrides: [agent=pc], flows: [bk, bk_d3], table: regret}
  r_ap:
    label: actor-physicist
    entry: train
    overrides: [agent=a2c, baseline=physicist, baseline.dtilde=null, loss.gamma=null]
    flows: [bk, bk_d3]
    table: regret
  # the white-BK rows of the tracking physicist: a relative advantage (A/|s|²: white BK is
  # scale-free, so P(t)s is optimal at every |s| and reweighting the states keeps the optimum
  # while taking the |s|² tails out of the gradient) at a constant lr 1e-3, chosen over the
  # preset's annealed 5e-3 on training seeds 5-19, and a wider exploration (init_std 0.5,
  # not 0.3; the calibrated physicist does worse with it) chosen on seeds 5-34
  # (docs/calibration.md); the gain is φ(t) alone (the form of P(t)s), not the preset's
  # φ(t, log|s|)
  r_ap_track:
    label: actor-physicist (tracking, TD(0))
    entry: train
    overrides: [agent=a2c, baseline=tracking, baseline.calibrate=false, baseline.dtilde=null, loss.gamma=null, loss.relative_advantage=true, optim.lr=0.001, optim.anneal_lr=false, agent.actor.init_std=0.5, agent.actor.observe_separation=false]
    flows: [bk, bk_d3]
    table: regret
  r_ap_resid:
    label: actor-physicist (residual)
    entry: train
    overrides: [agent=a2c, baseline=physicist_residual, baseline.dtilde=null, loss.gamma=null]
    flows: [bk, bk_d3]
    table: regret
  r_ap_calib:
    label: actor-physicist (calibrated)
    entry: train
    overrides: [agent=a2c, baseline=tracking, baseline.dtilde=null, loss.gamma=null, loss.relative_advantage=true, optim.lr=0.001, optim.anneal_lr=false, agent.actor.observe_separation=false]
    flows: [bk, bk_d3]
    table: regret
  r_a2c: {label: A2C (critic), entry: train, overrides: [agent=a2c, baseline=critic, loss.gamma=null], flows: [bk, bk_d3], table: regret}
  r_ppo: {label: PPO (critic), entry: train, overrides: [agent=ppo, baseline=critic, loss.gamma=null], flows: [bk, bk_d3], table: regret}
  r_ppo_physicist:
    label: PPO-physicist
    entry: train
    overrides: [agent=ppo, baseline=physicist, baseline.dtilde=null, loss.gamma=null]
    flows: [bk, bk_d3]
    table: regret
  # the swarm table (python -m pirl.swarm): M swimmers after one target, the cost per swimmer
  # over M and the cohesion weight λ; PC at the team optimum's stationary gains, the optimum
  # itself (white BK), and multi-agent PPO with the per-agent physicist or a learned critic.
  # Every white-BK job also scores its regret against the optimum on its own evaluation
  # episodes; the learners' regrets are heavy-tailed over seeds, hence five.
  s_pc:
    label: PC (φ*(β), φ*(β + λ))
    entry: swarm
    overrides: [marl=pc]
    flows: [bk, bk_colored, abc]
    grid: {swarm.swimmers: [1, 2, 4, 8, 16], swarm.cohesion: [0.0, 0.1, 1.0]}
    table: swarm
  s_optimal:
    label: optimum (Riccati)
    entry: swarm
    overrides: [marl=optimal]
    flows: [bk]
    grid: {swarm.swimmers: [1, 2, 4, 8, 16], swarm.cohesion: [0.0, 0.1, 1.0]}
    table: swarm
  # the learners train for the discounted objective the optimum solves (loss.gamma=null), on
  # batches of 40 steps (not the swarm default 50: the quick report's episodes are 40 steps),
  # for 1,000 episodes (at 250 the seeds' regrets spread over 3-6%: docs/swarm_training.md)
  # the physicist learner with the swarm's tracking physicist (its gains follow the actor's)
  # and TD(0) advantages, as the single swimmer's best (chosen over the fixed physicist and an
  # A2C-like single pass on seeds 2 and 3), each swimmer's advantage the swarm's mean (the
  # team's objective, the optimum's; chosen on seeds 2-7), its learning rate annealed to 0
  # (chosen on seeds 2-11: docs/swarm_training.md)
  s_ppo_physicist:
    label: PPO-physicist (tracking, team advantage)
    entry: swarm
    overrides: [marl=ppo, marl.value=physicist, marl.track=true, marl.team_advantage=true, loss.lmbda=0, loss.gamma=null, collector.rollout_steps=40, optim.anneal_lr=true]
    flows: [bk]
    grid: {swarm.swimmers: [1, 2, 4, 8], swarm.cohesion: [0.1, 1.0]}
    train_episodes: 1000
    table: swarm
  s_ippo:
    label: IPPO (critic)
    entry: swarm
    overrides: [marl=ppo, marl.value=critic, marl.centralised=false, loss.gamma=null, collector.rollout_steps=40]
    flows: [bk]
    grid: {swarm.swimmers: [1, 2, 4, 8], swarm.cohesion: [0.1]}
    train_episodes: 1000
    table: swarm
  s_mappo:
    label: MAPPO (critic)
    entry: swarm
    overrides: [marl=ppo, marl.value=critic, marl.centralised=true, loss.gamma=null, collector.rollout_steps=40]
    flows: [bk]
    grid: {swarm.swimmers: [1, 2, 4, 8], swarm.cohesion: [0.1]}
    train_episodes: 1000
    table: swarm
regret_against: optimal
# Table II columns compared seed by seed (method − against)
differences:
  - [ap_su, ap]
  - [ap_sut, ap]
  - [hybrid_auto, ap]
  - [hybrid_auto, pc]
  - [ap_calib, ap_track]
  - [ap_calib, ap_resid]
# the paper's second open question: the hybrid on principle against the better of its two parts
versus_best:
  - [hybrid_auto, ap, pc]
# flows beyond the named ones: white BK in d = 3
flow_variants:
  bk_d3: {name: bk, dim: 3}
# Sizes: `full` is the paper's protocol, `quick` (report.quick=true) shrinks everything, the
# jobs' episode length T (horizon; null: the flow's) included.
full: {seeds: 5, eval_episodes: 1000, train_episodes: 250, ap_paper_episodes: 250}
quick: {seeds: 1, eval_episodes: 32, train_episodes: 4, ap_paper_episodes: 1, extra_phis: false, horizon: 2.0}
# The trained runs the figures show: Fig. sep compares sep_methods at the row phi[flow]
# of each flow; Figs. return and pen_n_sep show `flow` at its row, Fig. short all its rows.
figures:
  flow: abc
  phi: {bk_colored: 0.574, abc: 1.1}
  sep_methods: [ap, ap_track, ap_calib, a2c, ppo]
  wide_methods: [ap_su, ap_sut]
  hybrid_grid: [ap, pc, hybrid, hybrid_auto]
