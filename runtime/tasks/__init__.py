"""Tasks the runtime can run a stack on: each a plugin found by entry point (`agentpkg.tasks`)."""
