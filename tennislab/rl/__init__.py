"""Reinforcement learning: rsl-rl-lib's PPO behind a thin VecEnv adapter (vecenv.py) and our
training loop with checkpoints, TensorBoard and a progress bar (ppo.py)."""
