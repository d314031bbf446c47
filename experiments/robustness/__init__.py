"""``p2t robustness``: plain against robust (marginalised) observers under image disturbances."""
