"""The one reach recipe: `python -m agentpkg.agents.low_reach.train --robot NAME_OR_FILE` trains, exports,
evaluates and writes the reach agent of any described arm with 6 or 7 revolute joints."""
