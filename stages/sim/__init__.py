"""Closed loop in the synthetic town (issue 26): the car that drives its own plans."""
