"""high_arrange: the high-level cube-arranging agent (any stable three-cell goal), learned from reward alone."""
