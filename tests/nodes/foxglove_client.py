"""A Foxglove WebSocket client on the standard library: what the Foxglove app does on connect.

RFC 6455 framing (client frames masked) and the Foxglove WebSocket protocol (v1): the server's
`serverInfo` and `advertise` text messages, a `subscribe` from the client, and binary
"message data" frames (opcode 0x01, uint32 subscription id, uint64 timestamp in ns, payload;
little endian). Independent of foxglove-sdk, which only serves.
"""
from __future__ import annotations

import base64
import json
import os
import socket
import struct
import time
from typing import Any, NamedTuple

# foxglove-sdk (as foxglove_bridge 3) speaks the protocol under this name; foxglove.websocket.v1,
# its former name, is refused at the handshake.
SUBPROTOCOL = 'foxglove.sdk.v1'


class MessageData(NamedTuple):
    """One binary message of a subscribed channel."""

    subscription: int
    timestamp_ns: int
    payload: bytes


class FoxgloveClient:
    """Connects, keeps the advertised channels, subscribes, and reads message data."""

    def __init__(self, host: str, port: int, *, timeout_s: float = 10.0) -> None:
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f'GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n'
                           f'Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n'
                           f'Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {SUBPROTOCOL}'
                           '\r\n\r\n').encode())
        head = b''
        while b'\r\n\r\n' not in head:
            chunk = self.sock.recv(1)
            if not chunk:
                raise ConnectionError(f'handshake cut short: {head!r}')
            head += chunk
        status = head.split(b'\r\n', 1)[0]
        if b' 101 ' not in status or SUBPROTOCOL.encode() not in head:
            raise ConnectionError(f'not a Foxglove WebSocket server: {head!r}')
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}    # topic -> advertised channel
        self.messages: list[MessageData] = []
        self._next_subscription = 1

    def _recv_exact(self, n: int) -> bytes:
        data = b''
        while len(data) < n:
            chunk = self.sock.recv(n - len(data))
            if not chunk:
                raise ConnectionError('connection closed')
            data += chunk
        return data

    def _read_frame(self) -> tuple[int, bytes]:
        first, second = self._recv_exact(2)
        length = second & 0x7F
        if length == 126:
            length = struct.unpack('>H', self._recv_exact(2))[0]
        elif length == 127:
            length = struct.unpack('>Q', self._recv_exact(8))[0]
        if second & 0x80:
            raise ConnectionError('the server masked a frame')
        return first & 0x0F, self._recv_exact(length)

    def _send(self, opcode: int, payload: bytes) -> None:
        mask = os.urandom(4)
        header = bytes([0x80 | opcode])
        n = len(payload)
        if n < 126:
            header += bytes([0x80 | n])
        elif n < 1 << 16:
            header += bytes([0x80 | 126]) + struct.pack('>H', n)
        else:
            header += bytes([0x80 | 127]) + struct.pack('>Q', n)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(header + mask + masked)

    def pump(self, duration_s: float) -> None:
        """Read whatever comes for `duration_s` (advertisements and message data)."""
        deadline = time.monotonic() + duration_s
        while (left := deadline - time.monotonic()) > 0:
            self.sock.settimeout(left)
            try:
                opcode, payload = self._read_frame()
            except socket.timeout:
                return
            if opcode == 0x1:
                self._on_text(json.loads(payload))
            elif opcode == 0x2 and payload[0] == 0x01:
                sub, stamp = struct.unpack_from('<IQ', payload, 1)
                self.messages.append(MessageData(sub, stamp, payload[13:]))
            elif opcode == 0x9:
                self._send(0xA, payload)
            elif opcode == 0x8:
                raise ConnectionError(f'server closed the connection: {payload!r}')

    def _on_text(self, msg: dict[str, Any]) -> None:
        if msg.get('op') == 'serverInfo':
            self.server_info = msg
        elif msg.get('op') == 'advertise':
            for channel in msg['channels']:
                self.channels[channel['topic']] = channel
        elif msg.get('op') == 'unadvertise':
            gone = set(msg['channelIds'])
            self.channels = {t: c for t, c in self.channels.items() if c['id'] not in gone}

    def wait_for_channels(self, topics: set[str], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not topics <= set(self.channels) and time.monotonic() < deadline:
            self.pump(0.1)
        if not topics <= set(self.channels):
            raise TimeoutError(f'channels {sorted(topics - set(self.channels))} not advertised '
                               f'within {timeout_s} s (have {sorted(self.channels)})')

    def subscribe(self, topic: str) -> int:
        """Subscribe the channel of `topic`; the subscription id its messages carry."""
        sub = self._next_subscription
        self._next_subscription += 1
        self._send(0x1, json.dumps({'op': 'subscribe', 'subscriptions': [
            {'id': sub, 'channelId': self.channels[topic]['id']}]}).encode())
        return sub

    def received(self, subscription: int) -> list[MessageData]:
        return [m for m in self.messages if m.subscription == subscription]

    def close(self) -> None:
        try:
            self._send(0x8, struct.pack('>H', 1000))
        except OSError:
            pass
        self.sock.close()
