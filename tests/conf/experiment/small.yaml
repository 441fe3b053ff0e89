# The tests' report (tests/test_report.py): one Table II row per flow, PC and the
# actor-physicist, white BK's regret table and a swarm table, passed with hydra.searchpath=[file://<tests/conf>] experiment=small.
# `full` (3 seeds, the references' gains) is only ever filled with hand-written eval.json files.
defaults:
  - base_experiment
  - _self_

name: small
rows:
  - {flow: bk_colored, phi: 0.574, paper_pc: -0.17589, paper_ap: -0.18143}
  - {flow: abc, phi: 1.1, paper_pc: -0.32381, paper_ap: -0.36321}
methods:
  pc:
    label: PC
    entry: evaluate
    overrides: [agent=pc]
    phi_key: agent.phi
    extra_phis: {bk_colored: [0.4, 0.9], abc: [0.8], bk: [0.574]}
  ap:
    label: actor-physicist
    entry: train
    overrides: [agent=a2c, baseline=physicist, baseline.dtilde=null]
    phi_key: baseline.phi
  optimal: {label: optimal, entry: evaluate, overrides: [agent=optimal], flows: [bk, bk_d3], table: regret}
  r_pc: {label: "PC at φ*", entry: evaluate, overrides: [agent=pc], flows: [bk, bk_d3], table: regret}
  # the swarm table: prescribed control over a grid of swarms (python -m pirl.swarm)
  s_pc:
    label: PC (swarm)
    entry: swarm
    overrides: [marl=pc]
    flows: [bk]
    grid: {swarm.swimmers: [1, 2], swarm.cohesion: [0.0]}
    table: swarm
regret_against: optimal
flow_variants:
  bk_d3: {name: bk, dim: 3}
full: {seeds: 3, eval_episodes: 1000, train_episodes: 250, ap_paper_episodes: 250}
quick: {seeds: 1, eval_episodes: 32, train_episodes: 4, ap_paper_episodes: 1, extra_phis: false, horizon: 2.0}
figures:
  flow: abc
  phi: {bk_colored: 0.574, abc: 1.1}
  sep_methods: [ap]
