"""canrig-controller: the controller of any registered rig as a daemon on a CAN bus.

The `rig` of the --config names the rig (the fine stage if absent); that rig's controller
program runs: it connects (every node answers SYNC), enables the drives over CiA 402, runs
the rig's scenario closed loop, disables the drives and writes the results.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from canwire.config import ConfigError
from canwire.daemon import EXIT_BAD_CONFIG, fail
from controller.rigs import DEFAULT_RIG, RIGS, config_rig

PROGRAM = "canrig controller"


def main(argv: list[str] | None = None) -> int:
    try:
        rig = rig_of(argv)
    except ConfigError as exc:
        return fail(PROGRAM, str(exc), EXIT_BAD_CONFIG)
    return RIGS[rig].controller_main(argv)


def rig_of(argv: list[str] | None) -> str:
    """The `rig` of the --config in argv (DEFAULT_RIG if none). A config that cannot be read goes
    on to the default rig's program, which fails with one line naming the problem (or shows --help)."""
    peek = argparse.ArgumentParser(add_help=False)
    peek.add_argument("--config")
    path = peek.parse_known_args(argv)[0].config
    if path is None or not Path(path).is_file():
        return DEFAULT_RIG
    return config_rig(path)


if __name__ == "__main__":
    sys.exit(main())
