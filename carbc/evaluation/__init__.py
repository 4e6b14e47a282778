"""Evaluation: episodes driven by any actor, scored as the course leaderboard does, on named seed protocols.

A stage below ``learning`` and ``reports``: it never imports them. Loading a trained run
is the caller's job (``carbc.learning.policy.RunSpec`` describes one).
"""
