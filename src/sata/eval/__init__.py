"""Rolling policies and experts out in the simulated tasks, and the statistics of their episodes."""
