"""Gymnasium environments (thin: integrate, disturb, measure, reward, render)."""
