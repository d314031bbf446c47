# CI: tiny frames, one strength of each.
out: runs/robustness-tiny
experiment: tiny
size: 3
areas:
- 0.1
probabilities:
- 1.0
stds:
- 10.0
occlusions:
- 0.1
noises:
- 10.0
shifts:
- 1
test: 2
validation: 2
