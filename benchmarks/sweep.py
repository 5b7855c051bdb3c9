"""The seed sweep's floors check as CI runs it: ``snocp sweep`` with the same arguments (see
``snocp sweep --help``), e.g. ``python benchmarks/sweep.py --check --ci``."""

import sys

from snocp.cli import main

if __name__ == "__main__":
    sys.exit(main(["sweep", *sys.argv[1:]]))
