"""Entry point: ``python eval.py --config=configs/<job>.py --workdir=DIR [--sweep=SPEC]``.

Jobs: ``eval`` (configs/eval.py: controllers x perturbation grid on the full model, see
:mod:`brachx.eval_grid`) and ``table1`` (configs/table1.py: the paper's Table 1, PD and GAIL
side by side, see :mod:`brachx.table1`).  Override fields with ``--config.<field>=value``.
Bad input: one line on stderr, exit 2, nothing written (see :mod:`brachx.cli`).
"""

from absl import app, flags, logging
from ml_collections import config_flags

from brachx import cli

_CONFIG = config_flags.DEFINE_config_file("config", None, "job config file", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "output directory")
_SWEEP = flags.DEFINE_string("sweep", "", "space-separated 'key=v1,v2,...' axes to sweep")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv: list[str]) -> int:
    logging.set_verbosity(logging.WARNING)  # keep orbax/jax INFO lines out of the tables
    if len(argv) > 1:
        return cli.fail("eval.py", f"unexpected arguments {argv[1:]}")
    path = config_flags.get_config_filename(flags.FLAGS["config"])
    try:
        config = cli.loaded_config(_CONFIG, path)
        module = cli.load_config_module(path)
    except cli.InputError as err:
        return cli.fail("eval.py", err)
    if config.get("job") not in ("eval", "table1"):
        return cli.fail("eval.py", f"job {config.get('job')!r} is not an evaluation (eval, table1)")
    return cli.train(config, _WORKDIR.value, _SWEEP.value, module, prog="eval.py")


if __name__ == "__main__":
    app.run(main, flags_parser=cli.absl_flags_parser("eval.py"))
