"""Evaluation programs of nmpc_gym: ``python -m evaluate.baselines`` runs the classical
baselines on every registered env; :mod:`evaluate.plots` draws paper-style figures."""
