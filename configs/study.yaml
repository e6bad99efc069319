# A study of the paper's rig (configs/paper.yaml, Tables 1 and 2): how the observers hold up against the loop
# rate, the encoder and the acceleration source, and against a plant whose friction and stiffness are not the
# model's (Monte Carlo: the emulated plant is drawn, the observers keep the configured model).
#
#   hil study --config configs/paper.yaml --spec configs/study.yaml --out studies/paper
#
# 18 grid cases + 100 samples of 5 s each (docs/guide/studies.md has the headline result).
duration: 5 s
grid:
  loop.rate: [500 Hz, 1000 Hz, 1500 Hz]     # 2 kHz would exceed the 1 Mbit/s bus (515 bits a cycle: 1.94 kHz)
  encoder.resolution: [65536 counts/rev, 1048576 counts/rev, 8388608 counts/rev]   # 2^16, 2^20, 2^23
  observer.acceleration: [second_difference, lowpass]   # lowpass: the 200 Hz FIR, its delay accounted for
random:
  samples: 100
  seed: 1
  plant.f_c: {scale: [0.5, 1.5]}    # Coulomb friction
  plant.f_v: {scale: [0.5, 1.5]}    # viscous friction
  plant.k1: {scale: [0.5, 2.0]}     # linear shaft stiffness
  plant.k2: {scale: [0.5, 2.0]}     # cubic shaft stiffness
