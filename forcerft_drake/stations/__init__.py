"""Stations behind the port contract of DESIGN.md: SimStation (simulated FR3)."""
