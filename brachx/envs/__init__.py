"""Environments: the full-model brachiation environment (:mod:`~brachx.envs.brachiation`),
what a job's full-model episodes share (:mod:`~brachx.envs.episodes`), the swing-model
environment GAIL trains in (:mod:`~brachx.envs.swing`) and both in brax's ``Env`` API
(:mod:`~brachx.envs.brax_env`, the one module that imports brax)."""
