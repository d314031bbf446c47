# The paper's data at 150 demonstrations (every default).
out: runs/robustness-paper
