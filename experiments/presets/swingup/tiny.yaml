# CI: small frames, a short plan, a handful of rollouts.
out: runs/swingup-tiny
env:
  task: swingup
  control_rate: 30.0
  physics_step: 0.011111111111111112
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
plan_iterations: 3
demo_hold: 5
test_hold: 30
sizes:
- 2
- 3
size: 3
students:
- koopman-authors
- linear
- koopman-authors+balance
- koopman-authors+dagger
- koopman-authors+relabel
balance_demos: 2
dagger_rounds: 1
dagger_rollouts: 2
test: 2
workers: 1
relabel_draws: 1
