"""Datasets: the perturbed expert swings (:mod:`~brachx.datasets.experts`) and the grasp
scenarios with the scripted teacher's data (:mod:`~brachx.datasets.grasp_data`)."""
