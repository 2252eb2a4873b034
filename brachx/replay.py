"""``python -m brachx.replay``: replay one episode, write its video and plots
(:mod:`brachx.app.replay`)."""

import sys

from brachx.app.replay import main

if __name__ == "__main__":
    sys.exit(main())
