"""The bottom layer: plumbing every other part uses (files, configs, errors, statistics).

Nothing here knows about robots, solvers or learning; it imports nothing from brachx.
"""
