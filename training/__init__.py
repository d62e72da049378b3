"""Residual RL on top of the reference policy, plain PPO, and their evaluation (stable-baselines3)."""
