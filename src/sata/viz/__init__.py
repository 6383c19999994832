"""Pictures and videos of observations and episodes."""
