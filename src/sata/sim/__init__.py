"""The simulator: the SaTA hand in MuJoCo with tactile fingertips (the tasks build on it)."""
