"""train package (placeholder until its issue lands)."""
