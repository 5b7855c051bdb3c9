"""The plant layer: what snocp controls. A plant is a gymnasium env with 1-D ``Box`` spaces plus
a :class:`Plant` spec (the time step, a state setter, labels, optionally its true equations).

``plant`` (the spec, the integrators) <- ``registry`` (id -> spec; snocp's own in ``envs``, one
file each) <- ``kwargs`` (``env.kwargs`` checked) <- ``setup`` (:func:`resolve`: the env made once,
the time step fixed). The names below load on first use, so importing this package imports
neither gymnasium nor PyBullet.
"""

import importlib

_NAMES = {
    "Plant": "plant",
    "PlantError": "plant",
    "INTEGRATORS": "plant",
    "check_positive": "plant",
    "register_plant": "registry",
    "get_plant": "registry",
    "registered_plants": "registry",
    "PlantSetup": "setup",
    "StateSetter": "setup",
    "resolve": "setup",
    "make_env": "setup",
}


def __getattr__(name: str):
    if name in _NAMES:
        return getattr(importlib.import_module(f"snocp.plants.{_NAMES[name]}"), name)
    raise AttributeError(f"module 'snocp.plants' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_NAMES))


__all__ = sorted(_NAMES)
