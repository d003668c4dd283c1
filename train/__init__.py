"""Trainers: direct differentiable rollouts and RL baselines on the Kuramoto environment."""
