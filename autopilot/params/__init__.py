"""Autopilot parameters: the declared table, the validated store, and the generated docs."""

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
