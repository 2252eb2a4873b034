"""Entry point: ``python eval.py --config=configs/eval.py --workdir=DIR``.

Jobs: ``eval`` (configs/eval.py: controllers x perturbation grid) and ``table1``
(configs/table1.py: the paper's Table 1, PD and GAIL side by side).
"""

import json
import sys
from pathlib import Path

from absl import app, flags
from ml_collections import config_flags

_CONFIG = config_flags.DEFINE_config_file("config", None, "job config file", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "output directory")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv: list[str]) -> int:
    del argv
    config, workdir = _CONFIG.value, Path(_WORKDIR.value)
    if config.job == "eval":
        from brachx import eval_grid as job
    elif config.job == "table1":
        from brachx import table1 as job
    else:
        print(f"eval.py: unknown job {config.job!r} (known: 'eval', 'table1')", file=sys.stderr)
        return 2
    try:
        job.validate(config)
    except ValueError as err:
        print(f"eval.py: {err}", file=sys.stderr)
        return 2
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / "config.json").write_text(json.dumps(config.to_dict(), indent=2, sort_keys=True))
    job.run(config, workdir)
    return 0


if __name__ == "__main__":
    app.run(main)
