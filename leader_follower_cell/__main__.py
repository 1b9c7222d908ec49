"""``python -m leader_follower_cell ...``: the ``cell`` command (leader_follower_cell.cli)."""

import sys

from leader_follower_cell.cli import main

sys.exit(main())
