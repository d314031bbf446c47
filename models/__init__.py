"""models package (placeholder until its issue lands)."""
