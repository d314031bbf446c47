# CI: one size, a few steps, two rates, a few rollouts, in this process (no worker processes to spawn).
out: runs/compare-tiny
experiment: tiny
sizes:
- 5
steps: 4
batch_size: 16
lrs:
- 0.001
- 0.003
check_every: 2
pooling: 4
features: 8
keypoints: 4
downsample: 1
window: 4
test: 2
robustness: false
workers: 1
