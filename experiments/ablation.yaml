# The README's main job: every IK solver on the force-closure grasps of every catalog object.
#   toolkit run experiments/ablation.yaml       -> results/ablation/ (relative to the current folder)
# Sized to finish in under 10 minutes on 2 cores with the process executor (440 trials in
# 6 min; the paper's Jacobian transpose takes most of it, 3.5 s per trial, then PyBullet's
# IK, 2.6 s, as the search's later passes, the pinch and the relaxed end-cap test, give a trial
# whose first 5 candidates all fail 5 more each).
# Each trial hands at most 5 force-closure candidates to IK, and each solver is bounded by
# restarts and iterations; the wall-clock budgets (time_budget_s) are only a safety net that
# does not bind, so the rows are reproducible whatever the machine load.
# The same seeds give every solver the same candidates (trial t of an object has one seed).
name: ablation
objects: [angrybird, bunny, detergent, detergent2, football, ironmanmask, package, pan, rugbyball, wheel, wood]
trials: 8
seed: 0
stages: ik
pipeline:
  search: {max_candidates: 5}
variants:
  - {name: transpose, ik: {name: transpose, max_restarts: 3, max_iterations: 500, time_budget_s: 30}}
  - {name: dls,       ik: {name: dls, max_restarts: 5, time_budget_s: 30}}
  - {name: pybullet,  ik: {name: pybullet, max_restarts: 3, refinements: 10, max_iterations: 100, time_budget_s: 30}}
  - {name: lm,        ik: {name: lm, max_restarts: 5, time_budget_s: 30}}
  - {name: analytic,  ik: {name: analytic, time_budget_s: 30}}
executor: {name: process, workers: 2}
