"""The ground-station monitor's view model and text rendering, free of ROS (`bhm-monitor`).

`MonitorState` keeps, per battery namespace, the last reading of each topic with the wall time it
was received; `render` turns that state and "now" into a text table. Nothing here knows message
classes: `bhm_nodes.tools.monitor` converts messages into the readings below. Every time is a
monotonic wall-clock time in seconds passed in by the caller, so tests inject the clock.

Warning levels of different sources share the package's one scale (`bhm_nodes.core.alerts.Level`):
the prognoser's `EodPrediction.warning` (NONE/LOW/CRITICAL), the estimate's status
(OK/WARN/ERROR), the `/diagnostics` statuses of the battery's nodes (OK/WARN/ERROR; STALE counts
as WARN) and `BatteryState.power_supply_health`. A battery's level is the worst of them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Generic, Iterable, Sequence, TypeVar

from bhm_nodes.core.alerts import Level


# sensor_msgs/BatteryState.power_supply_health -> (level, what it means).
_HEALTH = {
    0: (Level.OK, 'UNKNOWN'), 1: (Level.OK, 'GOOD'), 2: (Level.CRITICAL, 'OVERHEAT'),
    3: (Level.CRITICAL, 'DEAD'), 4: (Level.CRITICAL, 'OVERVOLTAGE'),
    5: (Level.WARN, 'UNSPEC_FAILURE'), 6: (Level.WARN, 'COLD'),
    7: (Level.WARN, 'WATCHDOG_TIMER_EXPIRE'), 8: (Level.WARN, 'SAFETY_TIMER_EXPIRE'),
}
_WARNING_HEALTH = (3, 5)      # DEAD, UNSPEC_FAILURE
_DIAGNOSTIC_STALE = 3

STATE_NO_DATA, STATE_LIVE, STATE_SILENT = 'no data yet', 'live', 'SILENT'

_ANSI = {Level.OK: '', Level.WARN: '\x1b[33m', Level.CRITICAL: '\x1b[1;31m'}
_ANSI_RESET = '\x1b[0m'


@dataclass(frozen=True)
class SocReading:
    """What the monitor shows of a `bhm/soc` message (current positive when discharging)."""

    soc: float
    soc_std: float
    voltage_v: float
    current_a: float
    estimator: str = ''
    status: int = 0
    status_message: str = ''
    frame_id: str = ''


@dataclass(frozen=True)
class EodReading:
    """What the monitor shows of a `bhm/eod` (or `bhm/aircraft/eod`) message."""

    method: str
    stamp_s: float
    rul_mean_s: float
    rul_lower_s: float
    rul_upper_s: float
    horizon_reached: bool = True
    horizon_s: float = math.nan
    warning: int = 0
    warning_message: str = ''
    frame_id: str = ''


@dataclass(frozen=True)
class StateReading:
    """What the monitor shows of a `bhm/battery_state` message (current positive discharging)."""

    voltage_v: float
    current_a: float
    health: int = 0


@dataclass(frozen=True)
class DiagnosticReading:
    """One `diagnostic_msgs/DiagnosticStatus` (level 0 OK, 1 WARN, 2 ERROR, 3 STALE)."""

    name: str
    level: int
    message: str = ''


@dataclass(frozen=True)
class PublisherQos:
    """The two QoS policies of a publisher that decide whether a subscription matches it."""

    reliable: bool
    transient_local: bool


def subscription_qos(publishers: Sequence[PublisherQos]) -> PublisherQos:
    """The strongest subscription QoS every publisher in `publishers` is compatible with.

    Reliable only if every publisher is reliable, transient local only if every one is: the rule
    of rmw's BEST_AVAILABLE policies (rmw_dds_common `qos_profile_get_best_available_for_
    subscription`), which rclpy applies only once, when the subscription is created. With no
    publisher the answer is reliable and transient local, which matches the bhm outputs.
    """
    return PublisherQos(reliable=all(p.reliable for p in publishers),
                        transient_local=all(p.transient_local for p in publishers))


def accepts(subscription: PublisherQos, publishers: Iterable[PublisherQos]) -> bool:
    """True if a subscription with these policies matches every publisher (DDS request/offer)."""
    return all((p.reliable or not subscription.reliable)
               and (p.transient_local or not subscription.transient_local) for p in publishers)


def battery_key(namespace: str) -> str:
    """Normalized battery namespace: 'b1', '/b1' and '/b1/' are all '/b1'; the root is '/'."""
    parts = [p for p in namespace.strip().split('/') if p]
    return '/' + '/'.join(parts)


def battery_from_topic(topic: str) -> str | None:
    """The battery namespace of a `<ns>/bhm/soc` or `<ns>/bhm/eod` topic, else None."""
    for suffix in ('/bhm/soc', '/bhm/eod'):
        if topic.endswith(suffix):
            return battery_key(topic[:-len(suffix)])
    return None


def battery_label(key: str) -> str:
    """How a battery namespace is shown: '/b1' -> 'b1', the root stays '/'."""
    return key.strip('/') or '/'


def health_level(health: int) -> tuple[Level, str]:
    """Level and meaning of a `power_supply_health` value (unknown values are a warning)."""
    return _HEALTH.get(int(health), (Level.WARN, f'unknown code {health}'))


def diagnostic_level(level: int) -> Level:
    """A DiagnosticStatus level on the one scale (ERROR is CRITICAL; STALE and unknown: WARN)."""
    return Level(level) if level in (Level.OK, Level.WARN, Level.CRITICAL) else Level.WARN


def _finite(x: float) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def format_soc(soc: float, soc_std: float) -> str:
    """'62.3 ± 1.2 %' from fractions; 'n/a' for a SOC that is not a number."""
    if not _finite(soc):
        return 'n/a'
    if not _finite(soc_std):
        return f'{100.0 * soc:.1f} ± n/a %'
    std = 100.0 * abs(soc_std)
    digits = 1 if std >= 1.0 else 2
    return f'{100.0 * soc:.1f} ± {std:.{digits}f} %'


def format_seconds(x: float) -> str:
    """A duration as whole seconds; 'inf' for an unreached bound, 'n/a' for not a number."""
    if math.isnan(x):
        return 'n/a'
    if math.isinf(x):
        return 'inf' if x > 0 else '-inf'
    return f'{x:.0f}'


def format_rul(eod: EodReading) -> str:
    """'312 s [280, 350]'; '> 3600 s' when the mean reached no EOD within the horizon."""
    if not (eod.horizon_reached and _finite(eod.rul_mean_s)):
        return f'> {eod.horizon_s:.0f} s' if _finite(eod.horizon_s) else 'beyond horizon'
    return (f'{format_seconds(eod.rul_mean_s)} s '
            f'[{format_seconds(eod.rul_lower_s)}, {format_seconds(eod.rul_upper_s)}]')


def format_age(age_s: float) -> str:
    """Age of a message: '0.4 s', '12 s', '5 min', '3 h'."""
    if not _finite(age_s):
        return '-'
    age_s = max(age_s, 0.0)
    if age_s < 10.0:
        return f'{age_s:.1f} s'
    if age_s < 120.0:
        return f'{age_s:.0f} s'
    if age_s < 7200.0:
        return f'{age_s / 60.0:.0f} min'
    return f'{age_s / 3600.0:.0f} h'


def _format_value(x: float, unit: str, digits: int) -> str:
    return f'{x:.{digits}f} {unit}' if _finite(x) else 'n/a'


R = TypeVar('R')


@dataclass(frozen=True)
class Received(Generic[R]):
    """A reading and the wall time (monotonic, s) it arrived."""

    reading: R
    at_s: float


@dataclass
class BatteryView:
    """Last readings of one battery, each with the wall time it was received."""

    key: str
    soc: Received[SocReading] | None = None
    state: Received[StateReading] | None = None
    eods: dict[str, Received[EodReading]] = field(default_factory=dict)
    # The prognoser publishes all its methods with one stamp, the first method first; the first
    # method drives its warnings, so the leader of the latest stamp is the one to show.
    group_stamp_s: float = math.nan
    group_leader: str = ''

    def last_received_s(self) -> float:
        """Wall time of the newest data message (SOC, battery state or prediction); NaN if none."""
        times = [r.at_s for r in (self.soc, self.state, *self.eods.values()) if r is not None]
        return max(times) if times else math.nan

    def ids(self) -> set[str]:
        """Names this battery goes by: its namespace and the frame_id of its messages."""
        names = {battery_label(self.key)}
        if self.soc is not None and self.soc.reading.frame_id:
            names.add(self.soc.reading.frame_id)
        names.update(r.reading.frame_id for r in self.eods.values() if r.reading.frame_id)
        return names

    def eod(self, method: str = '') -> Received[EodReading] | None:
        """The last prediction of `method` ('' = the method that leads each prediction)."""
        return self.eods.get(method or self.group_leader)


def merge_notes(notes: Sequence[tuple[str, str]]) -> tuple[str, ...]:
    """'source: message' lines, one per message: sources that repeat a message are merged.

    The nodes pass warnings on (the estimator's diagnostics quote the prognoser's as
    'prognoser: <message>'), so a message equal to another, or ending with ': ' and another,
    is the same warning.
    """
    groups: list[tuple[list[str], str]] = []
    for source, text in notes:
        for i, (names, kept) in enumerate(groups):
            if text == kept or text.endswith(f': {kept}') or kept.endswith(f': {text}'):
                groups[i] = (names + [source], min(text, kept, key=len))
                break
        else:
            groups.append(([source], text))
    return tuple(f'{", ".join(names)}: {text}' for names, text in groups)


@dataclass(frozen=True)
class BatteryLevel:
    """A battery's warning level and the sources that reached it, with their messages."""

    level: int
    notes: tuple[str, ...]

    @property
    def label(self) -> str:
        return Level(self.level).name


class MonitorState:
    """Batteries, their last readings, diagnostics and aircraft summaries, as received."""

    def __init__(self, *, silence_s: float = 3.0, method: str = '',
                 batteries: Iterable[str] = ()) -> None:
        if not (_finite(silence_s) and silence_s > 0):
            msg = f'silence_s must be a positive number of seconds, got {silence_s!r}'
            raise ValueError(msg)
        self.silence_s = float(silence_s)
        self.method = method
        self.batteries: dict[str, BatteryView] = {}
        self.diagnostics: dict[str, Received[DiagnosticReading]] = {}
        self.aircraft: dict[str, Received[EodReading]] = {}
        self.received = 0          # messages taken in so far
        self.bad_messages = 0
        self.last_bad = ''
        for key in batteries:
            self.add_battery(key)

    def add_battery(self, namespace: str) -> BatteryView:
        """Show this battery from now on (idempotent); returns its view."""
        key = battery_key(namespace)
        return self.batteries.setdefault(key, BatteryView(key))

    def on_soc(self, namespace: str, reading: SocReading, now_s: float) -> None:
        """A `bhm/soc` message arrived."""
        self.add_battery(namespace).soc = Received(reading, now_s)
        self.received += 1

    def on_state(self, namespace: str, reading: StateReading, now_s: float) -> None:
        """A `bhm/battery_state` message arrived."""
        self.add_battery(namespace).state = Received(reading, now_s)
        self.received += 1

    def on_eod(self, namespace: str, reading: EodReading, now_s: float) -> None:
        """A `bhm/eod` message arrived."""
        view = self.add_battery(namespace)
        if reading.stamp_s != view.group_stamp_s:
            view.group_stamp_s, view.group_leader = reading.stamp_s, reading.method
        view.eods[reading.method] = Received(reading, now_s)
        self.received += 1

    def on_aircraft(self, namespace: str, reading: EodReading, now_s: float) -> None:
        """A `bhm/aircraft/eod` message arrived (namespace of the summary node)."""
        self.aircraft[battery_key(namespace)] = Received(reading, now_s)
        self.received += 1

    def on_diagnostics(self, statuses: Iterable[DiagnosticReading], now_s: float) -> None:
        """A DiagnosticArray arrived: keep the `bhm/<battery>/<node>` statuses, ignore others."""
        self.received += 1
        for status in statuses:
            parts = status.name.split('/')
            if len(parts) >= 3 and parts[0] == 'bhm' and all(parts[1:]):
                self.diagnostics[status.name] = Received(status, now_s)

    def on_bad_message(self, reason: str) -> None:
        """A message could not be read; counted and shown, never fatal."""
        self.bad_messages += 1
        self.last_bad = reason

    def battery_state(self, view: BatteryView, now_s: float) -> str:
        """'no data yet', 'live', or 'SILENT' after `silence_s` without a data message."""
        last = view.last_received_s()
        if math.isnan(last):
            return STATE_NO_DATA
        return STATE_SILENT if now_s - last > self.silence_s else STATE_LIVE

    def battery_diagnostics(self, view: BatteryView, now_s: float) -> list[DiagnosticReading]:
        """The battery's node statuses received within `silence_s` (older ones are history)."""
        ids = view.ids()
        return [received.reading for name, received in sorted(self.diagnostics.items())
                if '/'.join(name.split('/')[1:-1]) in ids
                and now_s - received.at_s <= self.silence_s]

    def level(self, view: BatteryView, now_s: float) -> BatteryLevel:
        """Worst level of the prediction warning, estimate status, diagnostics and health."""
        sources: list[tuple[Level, str, str]] = []
        eod = view.eod(self.method)
        if eod is not None:
            warning = diagnostic_level(int(eod.reading.warning))
            sources.append((warning, 'rul', eod.reading.warning_message or warning.name))
        if view.soc is not None:
            status = diagnostic_level(int(view.soc.reading.status))
            sources.append((status, 'estimate',
                            view.soc.reading.status_message or status.name))
        for d in self.battery_diagnostics(view, now_s):
            stale = ' (stale)' if d.level == _DIAGNOSTIC_STALE else ''
            sources.append((diagnostic_level(int(d.level)), d.name.split('/')[-1],
                            f'{d.message}{stale}'))
        worst = max((lv for lv, _, _ in sources), default=Level.OK)
        if view.state is not None:
            health = int(view.state.reading.health)
            level, meaning = health_level(health)
            # DEAD and UNSPEC_FAILURE are how the bhm estimator writes its own critical and low
            # warnings into BatteryState: no news when another source already says as much.
            if health not in _WARNING_HEALTH or level > worst:
                sources.append((level, 'health', meaning))
            worst = max(worst, level)
        return BatteryLevel(worst, merge_notes([(src, text) for lv, src, text in sources
                                         if lv > Level.OK]))

    def all_have_data(self) -> bool:
        """True once there is a battery and each has a SOC estimate (used by `--once`)."""
        return bool(self.batteries) and all(v.soc is not None for v in self.batteries.values())

    def any_has_data(self) -> bool:
        """True if some battery received some data message."""
        return any(not math.isnan(v.last_received_s()) for v in self.batteries.values())


HEADERS = ('battery', 'state', 'level', 'SOC ± σ', 'voltage', 'discharge', 'RUL [lower, upper]',
           'method', 'age', 'RUL age')


def battery_row(state: MonitorState, view: BatteryView, now_s: float) -> tuple[list[str], BatteryLevel]:
    """The table cells of one battery, and its level."""
    condition = state.battery_state(view, now_s)
    if condition == STATE_NO_DATA:
        return [battery_label(view.key), condition] + ['-'] * (len(HEADERS) - 2), BatteryLevel(Level.OK, ())
    level = state.level(view, now_s)
    soc = view.soc.reading if view.soc else None
    measured: SocReading | StateReading | None = (
        soc if soc is not None else view.state.reading if view.state else None)
    eod = view.eod(state.method)
    cells = [
        battery_label(view.key), condition, level.label,
        format_soc(soc.soc, soc.soc_std) if soc is not None else '-',
        _format_value(measured.voltage_v, 'V', 2) if measured else '-',
        _format_value(measured.current_a, 'A', 1) if measured else '-',
        format_rul(eod.reading) if eod else '-',
        eod.reading.method if eod else '-',
        format_age(now_s - view.last_received_s()),
        format_age(now_s - eod.at_s) if eod else '-',
    ]
    return cells, level


def aircraft_line(key: str, received: Received[EodReading], now_s: float) -> str:
    """One line for an aircraft summary: limiting battery, RUL, level, age, stale batteries."""
    r = received.reading
    where = '' if key == '/' else f' {battery_label(key)}'
    text = (f'aircraft{where}: limited by {r.frame_id or "?"}, RUL {format_rul(r)}, '
            f'{diagnostic_level(int(r.warning)).name}, '
            f'age {format_age(now_s - received.at_s)}')
    return text + (f'; {r.warning_message}' if r.warning_message else '')


def _table(rows: Sequence[Sequence[str]]) -> list[str]:
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    return ['  '.join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]


def render(state: MonitorState, now_s: float, *, title: str = 'bhm-monitor',
           empty_hint: str = '', color: bool = False) -> str:
    """The whole block: a title line, one row per battery, notes, the aircraft summaries.

    Parameters
    ----------
    state, now_s
        What was received, and the present monotonic time (s) that ages are measured against.
    title
        First line (the caller puts the wall-clock time and the ROS domain there).
    empty_hint
        Shown when no battery is known yet (where the monitor is looking).
    color
        Colour the rows of batteries in WARN (yellow), CRITICAL or SILENT (red): ANSI, for a TTY.
    """
    lines = [title]
    views = [state.batteries[k] for k in sorted(state.batteries)]
    if not views:
        lines.append('no battery seen yet' + (f' ({empty_hint})' if empty_hint else ''))
    else:
        rows, levels = [list(HEADERS)], [Level.OK]
        for view in views:
            cells, level = battery_row(state, view, now_s)
            rows.append(cells)
            silent = cells[1] == STATE_SILENT
            levels.append(Level.CRITICAL if silent else level.level)
        table = _table(rows)
        for text, level in zip(table, levels):
            lines.append(f'{_ANSI[level]}{text}{_ANSI_RESET}' if color and _ANSI[level] else text)
        lines.extend(_notes(state, views, now_s))
    lines.extend(aircraft_line(k, r, now_s) for k, r in sorted(state.aircraft.items()))
    if state.bad_messages:
        lines.append(f'unreadable messages: {state.bad_messages} (last: {state.last_bad})')
    return '\n'.join(lines)


def _notes(state: MonitorState, views: Sequence[BatteryView], now_s: float) -> list[str]:
    notes = []
    for view in views:
        condition = state.battery_state(view, now_s)
        label = battery_label(view.key)
        if condition == STATE_SILENT:
            notes.append(f'  {label}: SILENT, no message for '
                         f'{format_age(now_s - view.last_received_s())} '
                         f'(last values shown)')
        if condition != STATE_NO_DATA:
            notes.extend(f'  {label}: {note}' for note in state.level(view, now_s).notes)
    return notes
