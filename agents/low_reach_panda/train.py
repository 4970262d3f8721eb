"""Train `low_reach_panda`: an alias of the one reach recipe with the robot fixed.

    python -m agentpkg.agents.low_reach_panda.train          # = python -m agentpkg.agents.low_reach.train --robot panda

Every option of `agents.low_reach.train` but `--robot` works here too.
"""
from agentpkg.agents.low_reach.train import main

if __name__ == "__main__":
    main(robot="panda")
