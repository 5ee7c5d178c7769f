"""The autopilot side of the gimbal: who the vehicle is, and what it last said about itself.

`Identity` is the one place our MAVLink system id lives: the links, the protocol and the motor backends
hold a reference to it and read `system_id` / `component_id` when they need them.
"""

from __future__ import annotations

import logging

from mavgimbal.mavlink_dialect import mavlink

log = logging.getLogger("mavgimbal.vehicle")

MAV_COMP_ID_GIMBAL = mavlink.MAV_COMP_ID_GIMBAL


class Identity:
    """Our system id, shared by every link of the component; learned from the autopilot's HEARTBEAT
    unless configured (a gimbal belongs to the system of the autopilot it is attached to, gimbal
    protocol v2 "Gimbal Device" and MAVLink's component-id rules)."""

    def __init__(self, system_id: int = 0, component_id: int = MAV_COMP_ID_GIMBAL) -> None:
        if not 0 <= system_id <= 255:
            raise ValueError(f"system id {system_id} out of range 0-255")
        if not 7 <= component_id <= 255:
            raise ValueError(f"component id {component_id} not allowed (7-255; 154 = MAV_COMP_ID_GIMBAL)")
        self.configured = system_id != 0
        self.system_id = system_id  # 0 until known
        self.component_id = component_id
        self.fallback = False  # sysid 1 used because no autopilot spoke within sysid_wait_s

    @property
    def known(self) -> bool:
        return self.system_id != 0

    @property
    def effective_system_id(self) -> int:
        return self.system_id or 1

    def learn(self, sysid: int) -> bool:
        if self.configured or (self.system_id == sysid and not self.fallback):
            return False
        changed = self.system_id != sysid
        self.system_id = sysid
        self.fallback = False
        if changed:
            log.info("system id %d learned from the autopilot's HEARTBEAT", sysid)
        return changed
