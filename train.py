"""Entry point: ``python train.py --config=configs/<job>.py --workdir=DIR``.

Jobs: ``experts`` (configs/experts.py, the perturbed expert dataset) and ``grasp``
(configs/grasp.py, the grasp regressor).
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
    workdir.mkdir(parents=True, exist_ok=True)
    resolved = config.to_dict()
    (workdir / "config.json").write_text(json.dumps(resolved, indent=2, sort_keys=True))
    if config.job == "experts":
        from brachx import experts, trajopt

        settings = {k: v for k, v in resolved.items() if k != "job"}
        try:
            experts.run(experts.ExpertSettings(**settings), workdir, resolved)
        except (trajopt.TrajoptInputError, ValueError) as err:
            print(f"train.py: {err}", file=sys.stderr)
            return 1
    elif config.job == "grasp":
        from brachx import grasp_net

        try:
            grasp_net.train_from_config(config, workdir)
        except (grasp_net.CheckpointError, ValueError) as err:
            print(f"train.py: {err}", file=sys.stderr)
            return 1
    else:
        print(f"train.py: unknown job {config.job!r} (known: 'experts', 'grasp')", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    app.run(main)
