"""Small-scale experiments (CPU budgets of minutes)."""
