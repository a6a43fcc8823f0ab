"""Simulators, estimator back ends for them, Monte-Carlo runner and experiment configs."""
