"""A fake quadrotor autopilot that speaks real MAVLink 2 over UDP (pymavlink), for tests and demos.

``python -m sitl.autopilot --connect udpout://127.0.0.1:14540 [--scenario FILE] [--record FILE]
[--profile lab|ardupilot|px4-onboard]`` flies a scripted scenario (`sitl.scenario`) and streams
what an ArduPilot- or PX4-flavoured copter streams (all from boot in the ``lab`` profile; in
``ardupilot`` only once asked by SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM; see
`sitl.autopilot.profiles`): HEARTBEAT (component 1), GLOBAL_POSITION_INT, ATTITUDE,
ATTITUDE_QUATERNION (ArduPilot flavour: only once a rate is requested), GPS_RAW_INT, SYS_STATUS,
EXTENDED_SYS_STATE, HOME_POSITION, and gimbal protocol v2 (GIMBAL_MANAGER_STATUS,
GIMBAL_DEVICE_ATTITUDE_STATUS; GIMBAL_MANAGER_INFORMATION, GIMBAL_DEVICE_INFORMATION and
AUTOPILOT_VERSION with MISSION_INT on request). It answers COMMAND_LONG/COMMAND_INT with
COMMAND_ACK, the mission protocol (upload, download, clear), parameters and TIMESYNC, and records
every STATUSTEXT (chunks reassembled), command and mission upload, and who sent it. ``--sysid N``
flies as another vehicle (messages addressed to another system are counted and ignored).

Tests import `FakeAutopilot`: a thread-owning object with ``start()``/``stop()`` (or ``with``),
fault hooks (`pause_heartbeats`, `blackhole`, `drop_fraction`, `reboot`, `gps_loss`, `corrupt`,
`fail_mission_download`, `offset_terrain`) and thread-safe record accessors.

With ``camera=True`` (or a `CameraSpec`) a MAVLink camera component (100) sends its HEARTBEAT,
CAMERA_SETTINGS and CAMERA_FOV_STATUS and answers requests for CAMERA_INFORMATION and
VIDEO_STREAM_INFORMATION; `set_zoom` zooms it mid-flight.

One concern per module: `link` (the UDP socket, framing, loss in the air), `streams` (what is
sent unasked, and when; messages sent on request), `camera` (the camera component), `mission`
(the mission protocol), `profiles` (what streams unasked), `commands` (COMMAND_*, PARAM_*, TIMESYNC,
REQUEST_DATA_STREAM), `statustext` (texts received), `peers` (heartbeats, ONBOARD_COMPUTER_STATUS
and NAMED_VALUEs received, with their sender), `faults` (what a test
can break), `fake` (the thread and the public surface), `cli` (``python -m sitl.autopilot``).
"""

from sitl.autopilot.cli import main
from sitl.autopilot.commands import CommandRecord, StreamRequest
from sitl.autopilot.fake import FakeAutopilot, wait_for
from sitl.autopilot.faults import Corruption, CorruptTarget
from sitl.autopilot.link import free_udp_port
from sitl.autopilot.mission import MISSION_ITEM_KEYS
from sitl.autopilot.profiles import ARDUPILOT_GROUPS, PROFILES, Profile, realistic_profile
from sitl.autopilot.statustext import StatusTextRecord
from sitl.autopilot.streams import CAPABILITIES, GIMBAL_DEVICE_ID, MODES, STREAMS

__all__ = [
    "ARDUPILOT_GROUPS",
    "CAPABILITIES",
    "GIMBAL_DEVICE_ID",
    "MISSION_ITEM_KEYS",
    "MODES",
    "PROFILES",
    "STREAMS",
    "CommandRecord",
    "CorruptTarget",
    "Corruption",
    "FakeAutopilot",
    "Profile",
    "StatusTextRecord",
    "StreamRequest",
    "free_udp_port",
    "main",
    "realistic_profile",
    "wait_for",
]
