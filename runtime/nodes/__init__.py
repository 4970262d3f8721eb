"""Nodes: small objects with typed ports and an explicit step, unaware of how messages travel."""
