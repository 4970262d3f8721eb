"""Train `low_reach_ur5e`: SB3 PPO on the batched kinematic simulation, export, evaluate, write the manifest.

    python -m agents.low_reach_ur5e.train                   # our default config, into this folder
    python -m agents.low_reach_ur5e.train --config seed     # the seed's Table 3
    python -m agents.low_reach_ur5e.train --out /tmp/x --steps 100000

Everything but the robot name lives in `agents.common_reach` (shared by both reach agents).
"""
from agents.common_reach import main

if __name__ == "__main__":
    main("ur5e")
