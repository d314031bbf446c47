env:
  task: balance
  control_rate: 60.0
  physics_step: 0.008333333333333333
  mass_scale: 1.05
  force_noise: 0.05
  encoder_counts: 600
  height: 125
  width: 160
  camera: fixed
  look: clean
  image_ops:
  - kind: blur
    kernel: 9
    sigma: 2.0
  image_seed: 0
sizes:
- 10
- 20
- 40
- 80
- 150
variants:
- none
form: unfolded
l1_grid:
- 0.0
- 1.0e-05
- 0.0001
- 0.001
ridge: 0.01
validation: 20
test: 100
horizon: 151
test_horizon: 601
box_scale: 0.6
workers: 2
seed: 0
robustness: true
selection: best
sparsity_margin: 0.05
noise_std: 0.0
mirror: true
translate: 2
