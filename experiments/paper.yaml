# The paper's protocol (Rojas-de-Silva & Suarez, Section VI and Tables I-III): its ten objects x 30
# trials, Algorithm 2's random triplets, level-by-level pairing, Ferrari-Canny with mu = 0.4 and
# threshold 0.03, then the Jacobian-transpose IK (the paper's solver) on each force-closure
# candidate until one is solved, and RRTConnect (OMPL, as in the paper) from home to that solution.
# The paper's own cells are in experiments/paper_reference.csv.
#   toolkit run experiments/paper.yaml          -> results/paper/ (relative to the current folder)
# Slow, not run in CI: with the paper's rules a trial whose candidates all fail IK runs to the
# search's 60 s budget (seed 0 of the rugby ball, the package and the pan: 17, 17 and 13
# candidates, none solved by the transpose IK, 64 s each), so it can take hours on 2 cores.
# Ctrl-C and run again to resume.
# The paper did not execute its grasps in physics; add the lift with stages: execute.
#
# Each value is marked (paper) where the paper gives it and (ours) where it does not; the
# toolkit's own extras are off. Thumb normals point away from the robot as in Fig. 4 and
# Algorithm 2; with this robot's arms the wrist, and so the thumb, is on the robot's side of the
# object, so the toolkit's default (thumb_normals: toward) reaches far more of its triplets; the
# paper's rule is kept here.
name: paper
objects: [angrybird, ironmanmask, detergent, detergent2, wheel, rugbyball, football, pan, wood, package]  # (paper)
trials: 30                                                    # (paper)
seed: 0
stages: plan
pipeline:
  cloud:    {name: surface, points: 20000, normals: fit}     # normals: a plane fit over the cloud (paper); 20000 samples (ours)
  approach: {name: closest_to_v}                              # the inertia axis nearest v first, then the others (paper)
  slicer:   {name: planar, step_m: 0.01, thickness_m: 0.004}  # d and the slab width (ours)
  sampler:  {name: random, nmax: 200, min_quality: 0.5,       # nmax and mQ (ours)
             normal_margin: 0.0, thumb_normals: away}         # the split by n . r at 0, thumbs away (paper)
  pairing:  {name: level_by_level}                            # (paper)
  metric:   {name: ferrari_canny, mu: 0.4, threshold: 0.03,   # (paper)
             cone_edges: 8}                                   # (ours)
  ik:       {name: transpose}                                 # (paper); its iterations and restarts (ours)
  planner:  {name: rrt_connect, time_limit_s: 5,              # RRTConnect (paper); 5 s (ours)
             straight_line_first: false}                      # extra off
  search:   {max_candidates: 50,                              # (ours: the paper tries every couple)
             ik_exclusion_radius_m: 0.0, ik_alternatives: 0}  # extras off
executor: {name: process}          # every core
