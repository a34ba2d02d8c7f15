"""shields: the thesis's safety filters as Gymnasium wrappers that certify any agent's action."""

from shields.conditions import (
    CBFCondition,
    Condition,
    DCBFCondition,
    ECBFCondition,
    RECBFCondition,
    SMCBFCondition,
    hocbf_gains,
)
from shields.errors import ShieldInfeasibleError, ShieldInfeasibleWarning
from shields.solvers import ActiveSetSolver, ExplicitSolver, HildrethSolver, OSQPSolver, Solution, Solver, make_solver

__all__ = [
    "CBFCondition",
    "Condition",
    "DCBFCondition",
    "ECBFCondition",
    "ActiveSetSolver",
    "ExplicitSolver",
    "HildrethSolver",
    "OSQPSolver",
    "RECBFCondition",
    "SMCBFCondition",
    "ShieldInfeasibleError",
    "ShieldInfeasibleWarning",
    "Solution",
    "Solver",
    "hocbf_gains",
    "make_solver",
]

from shields.wrapper import CBFShield, DCBFShield, ECBFShield, RECBFShield, Shield, SMCBFShield  # noqa: E402

__all__ += ["SHIELDS", "CBFShield", "DCBFShield", "ECBFShield", "RECBFShield", "SMCBFShield", "Shield"]

from shields.backup import BackupShield, lqr_level_set  # noqa: E402
from shields.backup_design import BackupDesign, design_backup  # noqa: E402
from shields.registry import SHIELDS  # noqa: E402

__all__ += ["BackupDesign", "BackupShield", "design_backup", "lqr_level_set"]

from shields.vector import ShieldTally, VectorShield  # noqa: E402

__all__ += ["ShieldTally", "VectorShield"]

from shields.action_repeat import ActionRepeat  # noqa: E402

__all__ += ["ActionRepeat"]

from shields.clf_cbf import ClfCbfQP, ClfCbfResult  # noqa: E402

__all__ += ["ClfCbfQP", "ClfCbfResult"]
