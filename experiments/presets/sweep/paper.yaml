# The paper's sweep: 10-150 demonstrations, 100 test rollouts (every default).
out: runs/paper
