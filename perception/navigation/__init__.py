"""Navigation policies (inference): the proposal network and the baselines,
the viewpoint grid and labels, and loading a policy from its checkpoint."""
