"""System/component ids and default ports, with the per-instance offset (as PX4 SITL's 4560 + instance)."""

from __future__ import annotations

from dataclasses import dataclass

# MAVLink ids. The vehicle's system id is 1 + instance, as PX4 SITL does.
AUTOPILOT_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
SIMULATOR_COMPONENT_ID = 220  # a fixed id for the physics process (no standard MAV_COMP_ID exists)
GCS_SYSTEM_ID = 255  # the usual ground-station system id

# Base ports; each instance adds its index.
SIM_PORT_BASE = 4560  # simulator <-> autopilot (the simulator listens, the autopilot connects)
GCS_MAVLINK_PORT_BASE = 14550  # autopilot -> MAVLink ground station (QGroundControl, MAVProxy)
ZENOH_PORT_BASE = 7447  # autopilot's zenoh peer listens here
VIEWER_WEB_PORT_BASE = 9090  # `vtav gcs view --web`: Rerun's web viewer (HTTP), as Rerun's own default
VIEWER_RELAY_PORT_BASE = 9876  # ... and the Rerun relay (gRPC) the viewer reads the recording from


@dataclass(frozen=True)
class Instance:
    """One simulator/autopilot pair on a machine; all addresses follow from its index."""

    index: int = 0

    def __post_init__(self) -> None:
        if not (0 <= self.index <= 99):
            raise ValueError(f"instance index must be 0..99, got {self.index!r}")

    @property
    def system_id(self) -> int:
        return 1 + self.index

    @property
    def vehicle_id(self) -> str:
        """The zenoh vehicle id of this instance (`vtav/<id>/...`)."""
        return f"v{self.index}"

    @property
    def sim_port(self) -> int:
        return SIM_PORT_BASE + self.index

    @property
    def gcs_mavlink_port(self) -> int:
        return GCS_MAVLINK_PORT_BASE + self.index

    @property
    def zenoh_port(self) -> int:
        return ZENOH_PORT_BASE + self.index

    @property
    def viewer_web_port(self) -> int:
        return VIEWER_WEB_PORT_BASE + self.index

    @property
    def viewer_relay_port(self) -> int:
        return VIEWER_RELAY_PORT_BASE + self.index

    def sim_listen(self, host: str = "127.0.0.1") -> str:
        """Connection string on which the simulator listens."""
        return f"udpin:{host}:{self.sim_port}"

    def sim_connect(self, host: str = "127.0.0.1") -> str:
        """Connection string with which the autopilot reaches the simulator."""
        return f"udpout:{host}:{self.sim_port}"

    def gcs_mavlink(self, host: str = "127.0.0.1") -> str:
        return f"udpout:{host}:{self.gcs_mavlink_port}"

    def zenoh_listen(self, host: str = "127.0.0.1", tls: bool = False) -> str:
        """The autopilot's zenoh listener: TCP, or TLS for a secure stack (``vtav sitl --secure``)."""
        return f"{'tls' if tls else 'tcp'}/{host}:{self.zenoh_port}"
