"""Entry point: ``python train.py --config=configs/<job>.py --workdir=DIR [--sweep=SPEC]``.

Jobs: ``experts`` (the perturbed expert dataset), ``grasp`` (the grasp regressor),
``gail`` (the GAIL swing policy) and ``gail_finetune`` (its DAgger fine-tune on the full
model); see :mod:`brachx.jobs`.  Override fields with ``--config.<field>=value``.
``--sweep='seed=0,1 lr=1e-4,1e-3'`` runs the cartesian product, one run per subfolder of
the workdir, and writes ``summary.csv`` and ``summary.md`` there (:mod:`brachx.app.sweep`).
Each run writes its resolved ``config.json`` and ``metrics.json``.  Bad input: one line on
stderr, exit 2, nothing written (:mod:`brachx.app.cli`).
"""

from absl import app

from brachx.app import cli

if __name__ == "__main__":
    app.run(cli.entry_point("train.py"), flags_parser=cli.absl_flags_parser("train.py"))
