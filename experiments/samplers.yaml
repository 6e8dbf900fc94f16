# Which triplet sampler gives reachable grasps: every sampler through contacts and IK on every
# catalog object, the analytic IK solver, 10 force-closure candidates per trial.
#   toolkit run experiments/samplers.yaml       -> results/samplers/ (relative to the current folder)
# About 2.5 minutes on 2 cores (132 trials).  Compare fc_pct (force closure), ik_pct (IK solved, of the
# force-closure trials) and the search times in summary.csv / report.md.
name: samplers
objects: [angrybird, bunny, detergent, detergent2, football, ironmanmask, package, pan, rugbyball, wheel, wood]
trials: 4
seed: 0
stages: ik
pipeline:
  search: {max_candidates: 10}
  ik: {name: analytic, time_budget_s: 30}
variants:
  - {name: cross_slice, sampler: {name: cross_slice}}
  - {name: opposed,     sampler: {name: opposed}}
  - {name: random,      sampler: {name: random}}
executor: {name: process, workers: 2}
