"""safe_envs: the plants of Chinelato (2022) as Gymnasium environments.

Importing the package registers the environments::

    import gymnasium as gym
    import safe_envs  # noqa: F401

    env = gym.make("safe_envs/ReactionWheelPendulum-v0")
"""

from importlib.metadata import PackageNotFoundError, version

from safe_envs.barrier import Barrier, BarrierDerivatives
from safe_envs.errors import ActionError, ParameterError, RelativeDegreeError
from safe_envs.model import ControlAffineModel
from safe_envs.registration import ENVS, register_envs, register_plant

register_envs()

try:
    __version__ = version("shieldgym")
except PackageNotFoundError:  # (run from a source tree that is not installed)
    __version__ = "0+unknown"

__all__ = [
    "__version__",
    "ENVS",
    "ActionError",
    "Barrier",
    "BarrierDerivatives",
    "ControlAffineModel",
    "ParameterError",
    "RelativeDegreeError",
    "register_plant",
]
