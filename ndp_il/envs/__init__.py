"""Simulated robots and tasks (MuJoCo)."""
