# 40 demonstrations, 5 epochs and 4-step windows: what fits about 15 minutes on 2 cores.
out: runs/compare-main
experiment: main
sizes:
- 40
epochs: 5
lrs:
- 0.001
window: 4
test: 30
validation: 10
checkpoint_every: 0
