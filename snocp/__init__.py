"""snocp: optimal control with learned, structured neural dynamics xdot = A(x,u) x + B(x,u) u.

Pipeline: collect (data) -> train (train) -> export (export) -> solve (ocp, mpc) -> evaluate.
Importing snocp registers its gymnasium environments.
"""
from snocp import envs as _envs  # noqa: F401  (registers snocp/TwoLinkArm-v0, snocp/CartPoleSwingUp-v0)

__version__ = "0.1.0"


def load_controller(problem_path, mode: str = "structured", **kwargs):
    """Build (or load from cache) everything a problem needs and return an MPC controller."""
    from snocp.api import load_controller as _load

    return _load(problem_path, mode=mode, **kwargs)


__all__ = ["load_controller", "__version__"]
