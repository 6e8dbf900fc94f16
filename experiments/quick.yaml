# A first look, in under a minute on 2 cores: 3 catalog objects x 2 IK solvers x 2 trials, up to IK.
#   toolkit run experiments/quick.yaml          -> results/quick/ (relative to the current folder)
# The IK solvers are bounded by restarts and iterations, not by their wall-clock budgets (kept as a
# safety net), so the rows are the same on any machine and with any executor (timings aside).
name: quick
objects: [rugbyball, wheel, bunny]
trials: 2
seed: 0
stages: ik
pipeline:
  search: {max_candidates: 5}       # force-closure candidates handed to IK per trial
variants:
  - {name: analytic, ik: {name: analytic, time_budget_s: 30}}
  - {name: lm,       ik: {name: lm, max_restarts: 5, time_budget_s: 30}}
executor: {name: process, workers: 2}
