# The soft joint with a model that is wrong: the emulated plant is drawn, every observer keeps
# configs/accelerometer_soft.yaml's model; y2 from the accelerometer and from the load encoder.
#
#   hil study --config configs/accelerometer_soft.yaml --spec configs/study_soft.yaml --out studies/soft
#
# 2 grid cases (the matched model) + 20 samples x 2 sources of 10 s each (docs/guide/soft-joint.md has the table).
duration: 10 s
observers: [proposed, conventional, rigid, luenberger, integrated, link]
grid:
  observer.acceleration: [accelerometer, second_difference]
random:
  samples: 20
  seed: 1
  at: every_grid_case               # each drawn plant with both sources of y2
  plant.f_c: {scale: [0.5, 1.5]}    # Coulomb friction
  plant.f_v: {scale: [0.5, 1.5]}    # viscous friction
  plant.k1: {scale: [0.8, 1.2]}     # linear shaft stiffness
  plant.J_l: {scale: [0.8, 1.2]}    # link inertia
