"""Build the FMUs from a checkout: ``python build_fmu.py [options of flexarm build]``.

The same as ``flexarm build`` (``harness.cli``); the build itself is ``harness.fmu_build.build_all``.
"""

import sys

from harness.cli import main

if __name__ == "__main__":
    sys.exit(main(["build", *sys.argv[1:]]))
