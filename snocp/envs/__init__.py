"""snocp's own plants, one file each. Importing this package registers their :class:`Plant`
specs (and, through them, their gymnasium ids): the same registry a user's plant goes into."""
from __future__ import annotations

from snocp.envs import cartpole_swingup, chain_arm, mountain_car, two_link_arm
from snocp.plants import register_plant

for _module in (two_link_arm, cartpole_swingup, chain_arm, mountain_car):
    register_plant(_module.PLANT)
