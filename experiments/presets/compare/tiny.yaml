# CI: one size, one epoch, a few rollouts.
out: runs/compare-tiny
experiment: tiny
sizes:
- 3
epochs: 1
lrs:
- 0.001
pooling: 4
features: 8
window: 4
test: 2
validation: 2
robustness: false
checkpoint_every: 0
