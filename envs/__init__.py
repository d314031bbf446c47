"""envs package (placeholder until its issue lands)."""
