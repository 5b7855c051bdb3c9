"""snocp's own plants, one file each. Importing this package registers their :class:`Plant`
specs (and, through them, their gymnasium ids): the same registry a user's plant goes into."""
from __future__ import annotations

import os
import sys


def _import_pybullet_quietly() -> None:
    """PyBullet prints its build time to stderr from C on import; once per process it would
    fill every log (and every worker's). Import it with the stderr descriptor muted."""
    if "pybullet" in sys.modules:
        return
    sys.stderr.flush()
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet  # noqa: F401
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


_import_pybullet_quietly()

from snocp.envs import cartpole_swingup, chain_arm, mountain_car, two_link_arm  # noqa: E402
from snocp.plants import register_plant  # noqa: E402

for _module in (two_link_arm, cartpole_swingup, chain_arm, mountain_car):
    register_plant(_module.PLANT)
