# A deployed policy on camera 0 at the deployment's own rate (every default; give --policy FILE).
out: runs/camera-paper
