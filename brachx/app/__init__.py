"""The top layer: the command line of ``train.py`` and ``eval.py`` (:mod:`~brachx.app.cli`),
parameter sweeps (:mod:`~brachx.app.sweep`), pictures and videos (:mod:`~brachx.app.render`),
episode replays (:mod:`~brachx.app.replay`, ``python -m brachx.replay``) and the demo
(:mod:`~brachx.app.demo`, ``python -m brachx.demo``)."""
