"""Environments: the full-model brachiation environment (:mod:`~brachx.envs.brachiation`),
what a job's full-model episodes share (:mod:`~brachx.envs.episodes`) and the swing-model
environment GAIL trains in (:mod:`~brachx.envs.swing`)."""
