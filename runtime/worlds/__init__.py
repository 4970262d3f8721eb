"""Worlds the runtime can run a stack in: the discrete grid world of the high level."""
