"""canrig controller: the motion controller of any registered rig, as a daemon (controller/daemon.py).

The `rig` of the --config names the rig (the fine stage if absent); the daemon connects, enables
the drives, holds the rig and runs the jobs a host requests over the bus until SIGTERM.
"""

from __future__ import annotations

import sys

from controller.daemon import main

if __name__ == "__main__":
    sys.exit(main())
