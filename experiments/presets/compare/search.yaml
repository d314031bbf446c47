# main's data and starts, three learning rates and the epoch (checked every 3) chosen on validation, 3x main's epochs (about an hour on 2 cores).
out: runs/compare-search
experiment: main
sizes:
- 40
lrs:
- 0.0003
- 0.001
- 0.003
window: 4
test: 30
validation: 10
checkpoint_every: 3
epoch_ties: earlier
