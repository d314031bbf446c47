# The main job's data at 40 demonstrations, a short grid.
out: runs/robustness-main
experiment: main
size: 40
areas:
- 0.1
occlusions:
- 0.1
- 0.2
noises:
- 10.0
shifts:
- 2
test: 30
validation: 10
