"""Policies with the stable-baselines3 ``predict()`` interface."""
