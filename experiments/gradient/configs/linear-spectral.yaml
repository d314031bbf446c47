# The raw-pixel linear observer with L1 and the paper's stability constraint ||A - B K||_2 <= 1 (K: the
# teacher's gain, read from the demonstrations' plant), trained by the proximal Gauss-Newton step: the L1
# and the ball taken exactly by the scaled proximal subproblem in the sketched metric (train/proximal.py),
# full batch. Measured on all 40 of the main job's demonstrations in BENCHMARKS.md ("Gradient descent with
# L1 and the ball against ADMM"): it reaches the constrained ADMM optimum. The paper's ball as stated costs
# the closed loops their success (DESIGN.md); drop max_norm for the L1 fit alone.
seed_everything: 0
trainer:
  default_root_dir: runs/train/linear-spectral
  max_epochs: 60
  accelerator: auto  # a GPU where there is one, else the CPU
  devices: auto
  num_nodes: 1
  strategy: auto  # DDP across devices and nodes as Lightning starts it
  callbacks:
    - class_path: p2t.experiments.gradient.validation.ClosedLoopValidation
      init_args: {every_n_epochs: 20, starts: 10}
model:
  observer:
    class_path: p2t_torch.LinearObserver
    init_args: {state_dim: 4, obs_dim: 20000, input_dim: 1}
  l1: 0.0001
  ridge: 0.01
  max_norm: 1.0
  gain: teacher
  optimizer: gauss-newton
  rank: 512
  lr: 1.0
  momentum: 0.6
data:
  path: runs/main/data/train.npz
  trajectories: 40
  validation: 0.2
  batch_size: null
