"""train: PPO behind the shield, collision-rate evaluation, the paper's example."""
