env: {}
experiment: paper
sizes:
- 150
students:
- linear
- sensor-filter
- keypoints-sensor-filter
- deep-koopman
- deep-koopman-lqr
seeds:
- 0
steps: 250
batch_size: 64
lrs:
- 0.0003
- 0.001
- 0.003
- 0.01
- 0.03
weight_decay: 0.0001
check_every: 50
held_out: 0.2
pooling: 5
frames: 2
features: 32
keypoints: 16
downsample: 2
window: 2
stride: null
mirror: false
test: 100
ridge: 0.01
head_ridge: 0.0001
robustness: true
excitation: 0.0
accelerator: auto
devices: 1
workers: null
