"""A pymavlink connection that speaks MAVLink 2 (common dialect) whatever the process's
MAVLINK20 / MAVLINK_DIALECT settings, sends as one component and reads without blocking.

`Link(url, system_id=..., component_id=...)` takes any pymavlink connection string:
`udpout:HOST:PORT` (send to a ground station or router), `udpin:ADDR:PORT` (listen),
`tcp:HOST:PORT`, `serial:/dev/ttyACM0:921600` or a bare device path (`/dev/ttyACM0`, with `baud`).
"""
from __future__ import annotations

from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

HEARTBEAT_TYPE = mavlink2.MAV_TYPE_ONBOARD_CONTROLLER


class LinkError(RuntimeError):
    """A MAVLink connection cannot be opened or used."""


def _serial_url(url: str) -> tuple[str, int | None]:
    """pymavlink's device and baud for a `serial:DEVICE[:BAUD]` string (it has no such prefix)."""
    if not url.startswith('serial:'):
        return url, None
    device, _, baud = url[len('serial:'):].partition(':')
    if not device:
        raise LinkError(f'{url!r}: expected serial:DEVICE[:BAUD]')
    try:
        return device, int(baud) if baud else None
    except ValueError as err:
        raise LinkError(f'{url!r}: the baud rate {baud!r} is not a number') from err


class Link:
    """One MAVLink connection, as component `component_id` of system `system_id`."""

    def __init__(self, url: str, *, system_id: int, component_id: int, baud: int = 921600) -> None:
        device, serial_baud = _serial_url(url)
        try:
            self.conn: Any = mavutil.mavlink_connection(
                device, baud=serial_baud or baud, source_system=system_id,
                source_component=component_id, autoreconnect=True)
        except Exception as err:   # pymavlink raises whatever its transport raises
            msg = f'cannot open MAVLink connection {url!r}: {type(err).__name__}: {err}'
            raise LinkError(msg) from err
        # MAVLink 2 (BATTERY_STATUS's voltages_ext, charge_state, ... are extensions), parsing
        # that reports bad bytes as BAD_DATA instead of raising.
        self.mav = mavlink2.MAVLink(self.conn, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.conn.mav = self.mav
        self.conn.WIRE_PROTOCOL_VERSION = mavlink2.WIRE_PROTOCOL_VERSION
        self.url = url
        self.system_id = system_id
        self.component_id = component_id

    def send(self, message: Any) -> None:
        """Send one encoded message (e.g. `link.mav.battery_status_encode(...)`)."""
        try:
            self.mav.send(message)
        except Exception as err:   # a socket or serial error
            raise LinkError(f'{self.url}: sending {message.get_type()} failed: {err}') from err

    def send_battery_status(self, fields: dict[str, Any]) -> None:
        """Send one BATTERY_STATUS from `bhm_nodes.mavlink.battery_fields.battery_status_fields`."""
        self.send(self.mav.battery_status_encode(**fields))

    def send_heartbeat(self) -> None:
        """HEARTBEAT of an onboard computer, as MAVROS sends its own."""
        self.send(self.mav.heartbeat_encode(HEARTBEAT_TYPE, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                                            mavlink2.MAV_STATE_ACTIVE))

    def request_interval(self, message_id: int, rate_hz: float, *, target_system: int,
                         target_component: int) -> None:
        """Ask the target to stream `message_id` at `rate_hz` (MAV_CMD_SET_MESSAGE_INTERVAL)."""
        self.send(self.mav.command_long_encode(
            target_system, target_component, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            float(message_id), 1e6 / rate_hz, 0.0, 0.0, 0.0, 0.0, 0.0))

    def receive(self, max_messages: int = 200) -> list[Any]:
        """The messages waiting, at most `max_messages`, without blocking (BAD_DATA included)."""
        out = []
        try:
            while len(out) < max_messages:
                msg = self.conn.recv_msg()
                if msg is None:
                    break
                out.append(msg)
        except Exception as err:   # a transport error: the caller counts it and tries again
            raise LinkError(f'{self.url}: receiving failed: {err}') from err
        return out

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:  # closing a dead transport: nothing left to do
            pass
