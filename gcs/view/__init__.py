"""Looking at a flight: the one layout (``gcs.view.scene``), live and offline, in Rerun; exports for Foxglove and
PlotJuggler (``gcs.view.export``). The viewers are the ``[view]`` extra: :func:`require` says how to install it."""

from __future__ import annotations

import importlib.util

#: What the viewer commands print when the extra is not installed (their exit status is then 2).
INSTALL_HINT = ("the viewer extra is not installed; install it with: pip install '.[view]' (in the project's folder; "
                "'.[mcap]' is enough for vtav log export --mcap)")

#: The modules of the extra, each with the distribution that brings it.
EXTRA_MODULES = {"rerun": "rerun-sdk", "mcap": "mcap", "mcap_protobuf": "mcap-protobuf-support",
                 "foxglove_schemas_protobuf": "foxglove-schemas-protobuf"}
#: What an MCAP export needs: the small ``[mcap]`` extra (``pip install '.[mcap]'``), no Rerun.
MCAP_MODULES = ("mcap", "mcap_protobuf", "foxglove_schemas_protobuf")


class ViewerMissing(RuntimeError):
    """The ``[view]`` extra (or a part of it) is not installed; the message says how to install it."""


def require(*modules: str) -> None:
    """ViewerMissing unless every one of ``modules`` (default: all of the extra's) can be imported."""
    missing = [EXTRA_MODULES.get(m, m) for m in (modules or tuple(EXTRA_MODULES))
               if importlib.util.find_spec(m) is None]
    if missing:
        raise ViewerMissing(f"{INSTALL_HINT} (missing: {', '.join(missing)})")
