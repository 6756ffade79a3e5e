"""Autopilot parameters: the declared table, the validated store, the generated docs, and the one binding
from parameter values to what the control loop uses (``binding.py``, which the package does not import: it
imports the laws, the monitors and the estimator it binds, and the rest of the autopilot imports the table)."""

from autopilot.params.store import ParamEntry, ParamError, ParamStore, check_value, format_number
from autopilot.params.table import BY_NAME, GROUPS, NAME_MAX_LEN, PARAMS, TYPES, ParamDef

__all__ = [
    "BY_NAME",
    "GROUPS",
    "NAME_MAX_LEN",
    "PARAMS",
    "TYPES",
    "ParamDef",
    "ParamEntry",
    "ParamError",
    "ParamStore",
    "check_value",
    "format_number",
]
