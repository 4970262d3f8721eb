"""Logic nodes: code (not registry agents) that a stack can name, e.g. the grid planner."""
