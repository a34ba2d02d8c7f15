"""The shields by the name the configs use (``shield: {type: ecbf, ...}``)."""

from __future__ import annotations

from typing import Any

from shields.backup import BackupShield
from shields.wrapper import CBFShield, DCBFShield, ECBFShield, RECBFShield, SMCBFShield

__all__ = ["SHIELDS"]

#: the shields by the name the configs use; ``backup`` is the never-infeasible backup-set shield
SHIELDS: dict[str, type[Any]] = {
    "cbf": CBFShield,
    "ecbf": ECBFShield,
    "recbf": RECBFShield,
    "smcbf": SMCBFShield,
    "dcbf": DCBFShield,
    "backup": BackupShield,
}
