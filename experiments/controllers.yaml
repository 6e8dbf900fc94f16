# Which grip holds? The execution controllers on the same planned grasps: the catalog objects of
# at most 1.5 kg and six shapes nobody tuned for (from toolkit bench e2e's generated set), 1 kg.
#   toolkit run experiments/controllers.yaml    -> results/controllers/
# Every variant runs the same search (the holding screen depends on the finger torque, which all
# three share), so trial t of an object executes the same grasp under each controller; the report's
# funnel and summary.csv count lifted, held (2 s) and every push of the disturbance test held.
# About 9 minutes on 2 cores (108 trials).
name: controllers
objects: [angrybird, bunny, football, ironmanmask, pan, rugbyball,
          gen0-00-superquadric, gen0-01-box, gen0-02-prism, gen0-03-torus, gen0-04-capsule, gen0-05-blob]
trials: 3
seed: 0
stages: execute
variants:
  - {name: squeeze_offset, controller: {name: squeeze_offset}}
  - {name: balanced_grip,  controller: {name: balanced_grip}}
  - {name: equal_grip,     controller: {name: equal_grip}}
executor: {name: process, workers: 2}
