# CI: tiny frames, a handful of rollouts.
out: runs/tiny
env:
  task: balance
  control_rate: 60.0
  physics_step: 0.008333333333333333
  mass_scale: 1.05
  force_noise: 0.05
  encoder_counts: 600
  height: 24
  width: 32
  camera: fixed
  look: clean
  image_ops:
  - kind: blur
    kernel: 3
    sigma: 0.5
  image_seed: 0
sizes:
- 3
- 5
l1_grid:
- 0.0
- 0.001
validation: 2
test: 3
horizon: 31
test_horizon: 61
workers: 1
