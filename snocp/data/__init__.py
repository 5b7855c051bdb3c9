"""The data layer: (x, u, xdot) samples from a plant (``collect``: random controls and
probes) or from a log (``logs``), in a :class:`~snocp.data.dataset.Dataset` (``dataset``)."""
