"""What each autopilot stack accepts, in one place: ``--autopilot ardupilot|px4|auto``.

Read from the stacks' sources (ArduPilot 4.6 ``AC_PrecLand_Companion`` and
``GCS_MAVLINK::handle_landing_target``; PX4's mavlink receiver) and checked for ArduPilot
against its SITL (docs/sitl.md):

- set-points: SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED, obeyed only in GUIDED
  (ArduPilot) / OFFBOARD (PX4); PX4 enters OFFBOARD only while a stream already runs.
- LANDING_TARGET, ArduPilot: MAV_FRAME_BODY_FRD (4.7 also LOCAL_FRD), x, y, z the target
  from the vehicle in body FRD and ``distance`` > 0; any other frame is dropped with one
  STATUSTEXT "Plnd: Frame not supported". PX4: MAV_FRAME_LOCAL_NED, x, y, z the target's
  local position.
- LANDING_TARGET ``time_usec``: ArduPilot takes any steady clock of the sender and learns
  its offset (``correct_offboard_timestamp``): we send our monotonic clock. PX4 reads its own
  boot time: we convert with the offset learnt from its ``time_boot_ms``.
- telemetry: both send nothing but HEARTBEAT until asked (SET_MESSAGE_INTERVAL; older
  ArduPilot only REQUEST_DATA_STREAM, which we also send it).
- the last centimetres: ArduPilot mode LAND, PX4 MAV_CMD_NAV_LAND; their land detectors disarm.
"""

from __future__ import annotations

from dataclasses import dataclass

from nestedtag.errors import ConfigError

__all__ = ["AutopilotProfile", "ARDUPILOT", "PX4", "PROFILES", "profile_for", "profile_from_heartbeat"]

# MAVLink enum values (common.xml), kept here so this module imports without pymavlink
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_FRAME_LOCAL_FRD = 20
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1

COPTER_MODES = {0: "STABILIZE", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND",
                16: "POSHOLD", 17: "BRAKE", 20: "GUIDED_NOGPS"}
PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
PX4_AUTO_SUB_MODES = {2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}


@dataclass(frozen=True)
class AutopilotProfile:
    name: str
    autopilot_id: int  # HEARTBEAT.autopilot
    control_mode: str  # the flight mode in which our set-points fly the vehicle
    landing_target_frame: int
    landing_target_relative: bool  # x, y, z from the vehicle (True) or the local position (False)
    landing_target_time: str  # "local": our monotonic clock; "autopilot": the autopilot's boot time
    request_data_stream: bool  # also send the legacy REQUEST_DATA_STREAM
    streams_before_mode: bool  # set-points must already stream before the control mode can be entered

    def mode_name(self, custom_mode: int) -> str:
        if self.name == "ardupilot":
            return COPTER_MODES.get(int(custom_mode), f"mode {custom_mode}")
        main, sub = (int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF
        name = PX4_MAIN_MODES.get(main, f"mode {main}")
        return f"{name}.{PX4_AUTO_SUB_MODES.get(sub, sub)}" if main == 4 else name

    def in_control_mode(self, custom_mode: int) -> bool:
        return self.mode_name(custom_mode) == self.control_mode


ARDUPILOT = AutopilotProfile("ardupilot", MAV_AUTOPILOT_ARDUPILOTMEGA, "GUIDED", MAV_FRAME_BODY_FRD, True,
                             "local", True, False)
PX4 = AutopilotProfile("px4", MAV_AUTOPILOT_PX4, "OFFBOARD", MAV_FRAME_LOCAL_NED, False, "autopilot", False, True)
PROFILES = {"ardupilot": ARDUPILOT, "px4": PX4}


def profile_for(name: str) -> AutopilotProfile | None:
    """The profile for ``--autopilot NAME``; None for ``auto`` (decided by the first HEARTBEAT)."""
    if name == "auto":
        return None
    try:
        return PROFILES[name]
    except KeyError:
        raise ConfigError(f"--autopilot {name!r}: choose ardupilot, px4 or auto") from None


def profile_from_heartbeat(autopilot: int) -> AutopilotProfile:
    for p in PROFILES.values():
        if p.autopilot_id == autopilot:
            return p
    raise ConfigError(f"the autopilot's HEARTBEAT says autopilot type {autopilot}, neither ArduPilot (3) nor PX4 "
                      "(12); pass --autopilot ardupilot or --autopilot px4 if it speaks one of their dialects")
