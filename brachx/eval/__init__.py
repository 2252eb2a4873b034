"""Evaluation on the full model: batched rollouts and their statistics
(:mod:`~brachx.eval.rollouts`) and evaluation cells of named controllers
(:mod:`~brachx.eval.runner`)."""
