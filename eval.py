"""Entry point: ``python eval.py --config=configs/<job>.py --workdir=DIR [--sweep=SPEC]``.

Jobs: ``eval`` (controllers x perturbation grid on the full model, :mod:`brachx.jobs.eval`)
and ``table1`` (the paper's Table 1, PD and GAIL side by side, :mod:`brachx.jobs.table1`).
Override fields with ``--config.<field>=value``.  Bad input: one line on stderr, exit 2,
nothing written (:mod:`brachx.app.cli`).
"""

from absl import app

from brachx.app import cli
from brachx.jobs import EVALUATION_JOBS

if __name__ == "__main__":
    main = cli.entry_point("eval.py", EVALUATION_JOBS)
    app.run(main, flags_parser=cli.absl_flags_parser("eval.py"))
