"""Entry point: ``python train.py --config=configs/<job>.py --workdir=DIR [--sweep=SPEC]``.

Jobs: ``experts`` (configs/experts.py, the perturbed expert dataset), ``grasp``
(configs/grasp.py, the grasp regressor) and ``gail`` (configs/gail.py).
Override fields with ``--config.<field>=value``.  ``--sweep='seed=0,1 lr=1e-4,1e-3'``
runs the cartesian product, one run per subfolder of the workdir, and writes
``summary.csv`` and ``summary.md`` there (see :mod:`brachx.sweep`).  Each run
writes its resolved ``config.json`` and ``metrics.json``.  Bad input: one line
on stderr, exit 2, nothing written (see :mod:`brachx.cli`).
"""

from absl import app, flags
from ml_collections import config_flags

from brachx import cli

_CONFIG = config_flags.DEFINE_config_file("config", None, "job config file", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "output directory")
_SWEEP = flags.DEFINE_string("sweep", "", "space-separated 'key=v1,v2,...' axes to sweep")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv: list[str]) -> int:
    if len(argv) > 1:
        return cli.fail("train.py", f"unexpected arguments {argv[1:]}")
    path = config_flags.get_config_filename(flags.FLAGS["config"])
    try:
        config = cli.loaded_config(_CONFIG, path)
        module = cli.load_config_module(path)
    except cli.InputError as err:
        return cli.fail("train.py", err)
    return cli.train(config, _WORKDIR.value, _SWEEP.value, module)


if __name__ == "__main__":
    app.run(main, flags_parser=cli.absl_flags_parser("train.py"))
