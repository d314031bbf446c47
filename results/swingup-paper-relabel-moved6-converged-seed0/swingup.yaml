env:
  task: swingup
  control_rate: 30.0
  physics_step: 0.011111111111111112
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
seconds: 3.0
planning_limit: 8.0
plan_iterations: 2000
terminal: lqr
demo_hold: 90
hold_excitation: 0.0
swing_excitation: 0.0
test_hold: 150
sizes:
- 20
size: 20
students:
- koopman-authors+relabel
balance_demos: 40
balance_scale: 1.0
dagger_rounds: 6
dagger_rollouts: 30
dagger_region: 0.6
relabel_draws: 3
relabel_noise: 3.0
relabel_ridge_dynamics: 0.0001
translate: 6
test: 100
start_noise: 0.0
ridge: 0.01
ridge_dynamics: 0.0
deep_steps: 250
deep_lrs:
- 0.003
- 0.01
- 0.03
- 0.1
deep_batch: 512
workers: 2
seed: 0
