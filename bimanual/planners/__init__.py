"""Planners (ours and the baselines) behind one interface."""
