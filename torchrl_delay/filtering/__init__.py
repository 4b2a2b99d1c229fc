"""Belief filtering (issue 3): Kalman step, transition models, the belief transform."""
