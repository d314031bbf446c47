# 40 demonstrations: every learned row 250 AdamW steps of 64 windows, 5 rates searched at seed 0, seeds 0-2;
# no disturbances (the paper preset scores them). About 30 minutes on 2 cores.
out: runs/compare-main
experiment: main
sizes:
- 40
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
