"""``python -m brachx.replay``: replay one episode, write its video and plots
(:mod:`brachx.app.replay`); with ``--run WORKDIR``, an episode of an evaluation run in MJX
and MuJoCo C (:mod:`brachx.app.replay_episode`)."""

import sys

from brachx.app import replay, replay_episode

if __name__ == "__main__":
    argv = sys.argv[1:]
    episode = any(a == "--run" or a.startswith("--run=") for a in argv)
    sys.exit((replay_episode if episode else replay).main(argv))
