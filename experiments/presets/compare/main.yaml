# 40 demonstrations: every learned row 250 AdamW steps of 64 windows, 5 rates searched at seed 0, seeds 0-2,
# trained two at a time (one thread each); no disturbances (the paper preset scores them). The keypoint CNN
# through the paper observer's head is left to the paper preset (0/30 at every seed here, 10 minutes).
# About 30 minutes on 2 cores.
out: runs/compare-main
experiment: main
sizes:
- 40
students:
- linear
- pooled-linear
- sensor-filter
- keypoints-sensor-filter
- cnn-linear
- cloned-cnn
- deep-koopman
- deep-koopman-lqr
seeds:
- 0
- 1
- 2
steps: 250
batch_size: 64
check_every: 50
window: 2
test: 30
robustness: false
