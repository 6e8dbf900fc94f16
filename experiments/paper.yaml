# The paper's protocol (Rojas-de-Silva & Suarez, Tables I-III): 10 catalog objects x 30 trials,
# Algorithm 2's random triplets, level-by-level pairing, Ferrari-Canny with mu = 0.4 and
# threshold 0.03, then the Jacobian-transpose IK (the paper's solver) on each force-closure
# candidate until one is solved, and RRTConnect (OMPL, as in the paper) from home to that
# solution: the paper's Table III columns (grasp, IK and planning times, path %).
#   toolkit run experiments/paper.yaml          -> results/paper/ (relative to the current folder)
# Slow, not run in CI: a trial whose candidates all fail IK tries 50 of them with the transpose
# solver's full budget, ~35 s (measured on rugbyball and wheel), so ~2 hours on 2 cores.
# Ctrl-C and run again to resume. The catalog's eleventh object,
# detergent2, is a second detergent bottle and is left out to keep the paper's ten.
# The paper did not execute its grasps in physics; add the lift with stages: execute.
name: paper
objects: [rugbyball, wheel, detergent, football, pan, wood, package, angrybird, ironmanmask, bunny]
trials: 30
seed: 0
stages: plan
pipeline:
  cloud:    {name: surface, points: 20000, normals: fit}   # the paper's normals: a plane fit over the cloud
  approach: {name: closest_to_v}
  slicer:   {name: planar, step_m: 0.01, thickness_m: 0.004}
  sampler:  {name: random, nmax: 200, min_quality: 0.5}
  pairing:  {name: level_by_level}
  metric:   {name: ferrari_canny, mu: 0.4, cone_edges: 8, threshold: 0.03}
  ik:       {name: transpose}
  planner:  {name: rrt_connect, time_limit_s: 5}
  search:   {max_candidates: 50}
executor: {name: process}          # every core
