"""``python -m brachx.demo``: the main job on the embedded default robot
(:mod:`brachx.app.demo`)."""

import sys

from brachx.app.demo import main

if __name__ == "__main__":
    sys.exit(main())
