"""`sensor_replay.publish_waiting`: a publish refused by a full reliable subscriber is sent again
after waiting for acknowledgements, never dropped; a subscriber that acknowledges nothing for
`PUBLISH_RETRY_S` stops the replay with a clear error; a shutdown ends it quietly. `flush`, at
the end: waits however many heartbeats the last messages take, within the same limit."""
from __future__ import annotations

from typing import Any

import pytest

from bhm_nodes.ros import sensor_replay
from bhm_nodes.ros.sensor_replay import ReplayStalled, flush, publish_waiting


class RefusingPublisher:
    """Raises as rclpy does on a middleware timeout for the first `refusals` publishes."""

    topic_name = '/b1/battery/state'

    def __init__(self, refusals: int, unacked_waits: int = 10**6) -> None:
        self.refusals = refusals
        self.unacked_waits = unacked_waits   # waits that time out before all is acknowledged
        self.sent: list[Any] = []
        self.waits = 0

    def publish(self, msg: Any) -> None:
        if self.refusals > 0:
            self.refusals -= 1
            raise RuntimeError('Failed to publish: timeout')
        self.sent.append(msg)

    def wait_for_all_acked(self, timeout: Any) -> bool:
        self.waits += 1
        return self.waits > self.unacked_waits


@pytest.fixture
def running(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sensor_replay.rclpy, 'ok', lambda: True)


def test_a_refused_message_is_sent_again_after_waiting(running: None) -> None:
    pub = RefusingPublisher(refusals=3)
    assert publish_waiting(pub, 'm1')
    assert publish_waiting(pub, 'm2')
    assert pub.sent == ['m1', 'm2'] and pub.waits == 3


def test_a_subscriber_that_never_acknowledges_stops_the_replay(
        running: None, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sensor_replay, 'PUBLISH_RETRY_S', 0.0)
    pub = RefusingPublisher(refusals=10**6)
    with pytest.raises(ReplayStalled, match=r'/b1/battery/state: a subscriber has acknowledged '
                                            r'nothing for 0 s \(Failed to publish: timeout\)'):
        publish_waiting(pub, 'm')
    assert pub.sent == []


def test_a_shutdown_while_refused_ends_quietly(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sensor_replay.rclpy, 'ok', lambda: False)
    pub = RefusingPublisher(refusals=1)
    assert not publish_waiting(pub, 'm')
    assert pub.sent == [] and pub.waits == 0


def test_the_end_waits_until_the_last_messages_are_acknowledged(running: None) -> None:
    pub = RefusingPublisher(refusals=0, unacked_waits=12)   # 6 s of 0.5 s waits: 2 heartbeats
    assert flush(pub)
    assert pub.waits == 13


def test_the_end_gives_up_on_a_subscriber_that_never_acknowledges(
        running: None, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sensor_replay, 'PUBLISH_RETRY_S', 0.0)
    with pytest.raises(ReplayStalled, match=r'/b1/battery/state: a subscriber has not '
                                            r'acknowledged the last messages for 0 s'):
        flush(RefusingPublisher(refusals=0))


def test_a_shutdown_while_flushing_ends_quietly(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sensor_replay.rclpy, 'ok', lambda: False)
    assert not flush(RefusingPublisher(refusals=0))
