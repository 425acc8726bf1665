"""Motion: the paths the planner and the simulation share, and joint paths along them."""
