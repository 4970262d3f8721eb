"""high_stacking: the high-level cube-stacking DQN agent (training, network, evaluation, card)."""
