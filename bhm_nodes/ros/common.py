"""What every bhm node shares: declared parameters with ranges, QoS profiles, and `main()`.

Parameters are declared from a table of `Param` with a `ParameterDescriptor` (description,
range, read-only), so rclpy itself rejects a wrong type or an out-of-range value from a params
file or the command line. A parameter given to the node that it does not declare (a misspelt
`-p estimatr:=ukf`, which rclpy would ignore) is refused with the nearest declared name. Any
configuration error ends the node at start-up with one clear fatal line and exit code 1
(`run_node`).
"""
from __future__ import annotations

import importlib
import os
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
from rclpy.utilities import remove_ros_args

from bhm_nodes.config.schema import nearest
from bhm_nodes.core.alerts import RUL_STATISTICS, BatteryWarnings, Thresholds, WarningConfig
from bhm_nodes.core.battery import Battery, BatteryFileError, load_battery
from bhm_nodes.core.flight_plan import FlightPlanError
from bhm_nodes.recordings.recording import RecordingError
from bhm_nodes.config.share import packaged_battery_file
from bhm_nodes.tools.cli import node_parser, summary_of

# Sensor input: best effort is compatible with best-effort (MAVROS) and reliable publishers.
SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
# Outputs: reliable, and the last few kept for subscribers that join late.
OUTPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Input between our own nodes: reliable, deep enough for bursts of a fast replay.
INTERNAL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=500,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)


class ConfigError(ValueError):
    """A node cannot configure itself from its parameters."""


@dataclass(frozen=True)
class Param:
    """One declared parameter: name, default (its type is the parameter's), description, range."""

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    read_only: bool = True


def declare(node: Node, params: Sequence[Param]) -> dict[str, Any]:
    """Declare `params`, all of the node's parameters, on `node` and return their values; raise
    ConfigError on a bad one, or on a parameter given to the node that is not among them."""
    values: dict[str, Any] = {}
    for p in params:
        descriptor = ParameterDescriptor(description=p.description, read_only=p.read_only)
        if p.low is not None and p.high is not None:
            if isinstance(p.default, bool):
                pass
            elif isinstance(p.default, int):
                descriptor.integer_range = [IntegerRange(from_value=int(p.low),
                                                         to_value=int(p.high), step=1)]
            elif isinstance(p.default, float):
                descriptor.floating_point_range = [FloatingPointRange(
                    from_value=float(p.low), to_value=float(p.high), step=0.0)]
        try:
            values[p.name] = node.declare_parameter(p.name, p.default, descriptor).value
        except InvalidParameterTypeException as err:
            kind = type(p.default).__name__
            hint = ' (write floats with a decimal point, e.g. 20.0)' if kind == 'float' else ''
            msg = f'parameter {p.name!r} must be of type {kind}{hint}: {err}'
            raise ConfigError(msg) from err
        except (InvalidParameterValueException, ParameterException) as err:
            msg = f'parameter {p.name!r} ({p.description}): {err}'
            raise ConfigError(msg) from err
    check_undeclared(node)
    return values


# Warning thresholds, the same parameters on the estimator and the prognoser (one params file
# with a `/**:` section sets both).
SOC_WARNING_PARAMS = (
    Param('soc_warn', 0.25, 'SOC below which the battery is reported low (fraction)', 0.0, 1.0),
    Param('soc_critical', 0.15, 'SOC below which the battery is reported critical', 0.0, 1.0),
    Param('soc_hysteresis', 0.02, 'SOC margin before a level is released', 0.0, 0.5),
)
WARNING_PARAMS = (
    *SOC_WARNING_PARAMS,
    Param('rul_reserve_s', 0.0, 'time still needed once the aircraft turns back (e.g. return '
          'home and land), s; RUL thresholds apply to RUL minus this', 0.0, 86400.0),
    Param('rul_warn_s', 120.0, 'RUL margin over the reserve below which a LOW warning is '
          'raised, s', 0.0, 86400.0),
    Param('rul_critical_s', 60.0, 'RUL margin over the reserve below which a CRITICAL warning '
          'is raised, s', 0.0, 86400.0),
    Param('rul_hysteresis_s', 10.0, 'RUL margin before a warning is released, s', 0.0, 3600.0),
    Param('rul_statistic', 'lower', f'RUL compared with the thresholds, one of '
          f'{", ".join(RUL_STATISTICS)} (lower = the lower bound: cautious)'),
)


# Parameters rclpy itself declares, or declares on use (QoS overrides of a publisher).
_ROS_PARAMETERS = ('use_sim_time', 'start_type_description_service')
_ROS_PREFIXES = ('qos_overrides.',)
# The node modules, by executable: a params file's `/**:` section may be shared by several.
NODE_MODULES = {'estimator': 'estimator_node', 'prognoser': 'prognoser_node',
                'sensor_replay': 'sensor_replay', 'recorder': 'recorder',
                'aircraft_summary': 'aircraft_summary', 'mavlink_bridge': 'mavlink_bridge'}


def _owners(name: str) -> list[str]:
    """The bhm nodes that declare a parameter `name` (their modules imported on this rare path)."""
    owners = []
    for node, module in NODE_MODULES.items():
        params = getattr(importlib.import_module(f'bhm_nodes.ros.{module}'), 'PARAMS', ())
        if any(p.name == name for p in params):
            owners.append(node)
    return owners


def check_undeclared(node: Node) -> None:
    """Refuse a parameter given to `node` (a params file's section for its name or `/**`, `-p`)
    that no bhm node declares, naming the nearest one `node` declares; ConfigError. One that
    another bhm node declares (a shared `/**` section) is ignored with one warning line."""
    # rclpy has no public listing of the values it was given: they are kept in
    # `_parameter_overrides` (params files and -p, already filtered to this node's name).
    given = getattr(node, '_parameter_overrides', {})
    declared = list(node.list_parameters([], 0).names)   # depth 0: every name
    for name in given:
        if (name in declared or name in _ROS_PARAMETERS
                or any(name.startswith(prefix) for prefix in _ROS_PREFIXES)):
            continue
        owners = _owners(name)
        if owners:
            node.get_logger().warning(
                f'parameter {name!r} is not one of this node\'s (it is {", ".join(owners)}\'s): '
                'ignored')
            continue
        own = sorted(d for d in declared if d not in _ROS_PARAMETERS)
        guess = nearest(name, own)
        hint = (f' (did you mean {guess!r}?)' if guess is not None
                else f' (declared: {", ".join(own)})')
        msg = f'unknown parameter {name!r}{hint}'
        raise ConfigError(msg)


def warnings_from_params(p: dict[str, Any]) -> BatteryWarnings:
    """The battery's warning levels from the WARNING_PARAMS values; ConfigError if inconsistent."""
    try:
        return BatteryWarnings(WarningConfig(
            soc=Thresholds(p['soc_warn'], p['soc_critical'], p['soc_hysteresis']),
            rul=Thresholds(p['rul_warn_s'], p['rul_critical_s'], p['rul_hysteresis_s']),
            rul_reserve_s=p['rul_reserve_s'], rul_statistic=p['rul_statistic']))
    except ValueError as err:
        raise ConfigError(f'warning thresholds: {err}') from err


def battery_from_param(path: str) -> Battery:
    """Load the battery file named by a `battery_file` parameter ('' = the packaged preset)."""
    return load_battery(path if path else packaged_battery_file())


class SinceLastReport:
    """How much a running count has grown since the last call (for a diagnostics report that
    warns about what happened since the one before)."""

    def __init__(self) -> None:
        self._reported = 0

    def __call__(self, count: int) -> int:
        grown, self._reported = count - self._reported, count
        return grown


class Throttle:
    """Lets a message through at most once per `period_s` of wall time; counts the rest."""

    def __init__(self, period_s: float = 5.0) -> None:
        self.period_s = period_s
        self._last = -float('inf')
        self.suppressed = 0

    def ready(self) -> bool:
        now = time.monotonic()
        if now - self._last >= self.period_s:
            self._last = now
            return True
        self.suppressed += 1
        return False


EXECUTORS = ('single_threaded', 'events')
EXECUTOR_PARAM = Param(
    'executor', 'single_threaded',
    "rclpy executor: single_threaded, or events (rclpy's experimental C++ EventsExecutor: "
    'about half the CPU per message of an rclpy subscription, for high sample rates)')


SAMPLE_PATHS = ('rcl', 'rclpy')
SAMPLE_PATH_PARAM = Param(
    'sample_path', 'rcl', "how the per-sample messages come in: rcl (the C extension "
    "bhm_nodes.ros._sample_loop on this node's rcl handle, for high rates) or rclpy (an rclpy "
    'subscription)')


def check_sample_path(name: str) -> str:
    """Return `name` if it is one of SAMPLE_PATHS, else raise ConfigError."""
    if name not in SAMPLE_PATHS:
        msg = f"parameter 'sample_path' must be one of {SAMPLE_PATHS}, got {name!r}"
        raise ConfigError(msg)
    return name


def load_sample_loop(node: Node) -> Any:
    """The C extension `bhm_nodes.ros._sample_loop`, or None (with a warning: the node then
    takes its rclpy sample path) if this install has none."""
    try:
        from bhm_nodes.ros import _sample_loop
    except ImportError as err:
        node.get_logger().warn(
            f"sample_path 'rcl' needs the C extension bhm_nodes.ros._sample_loop, which cannot "
            f"be loaded ({err}): using the rclpy sample path (more CPU per sample); 'make "
            f"setup' builds it")
        return None
    return _sample_loop


NICE_PARAM = Param(
    'nice', 10, 'niceness this process runs at, at least (all its threads; 0 = as started): '
    'predictions are background work that must not delay the estimators on the same cores',
    0, 19)


def raise_niceness(nice: int) -> tuple[int, str]:
    """Raise the niceness of every thread of this process to at least `nice` (never lower it,
    which would need privileges); return the niceness now and a problem ('' if none).

    On Linux niceness belongs to each thread, and the middleware's threads exist before a node is
    made, so each of /proc/self/task is set; threads made afterwards inherit their creator's."""
    low, high = int(NICE_PARAM.low), int(NICE_PARAM.high)   # type: ignore[arg-type]
    if not low <= nice <= high:
        msg = f'niceness must be within {low}..{high}, got {nice}'
        raise ConfigError(msg)
    try:
        threads = [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        threads = [0]   # no procfs: the calling thread (the whole process elsewhere)
    problems = []
    for tid in threads:
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) < nice:
                os.setpriority(os.PRIO_PROCESS, tid, nice)
        except ProcessLookupError:
            continue    # the thread ended meanwhile
        except OSError as err:
            problems.append(f'thread {tid}: {err}')
    now = os.getpriority(os.PRIO_PROCESS, 0)
    return now, '; '.join(problems)


def qos_numbers(profile: QoSProfile) -> tuple[int, int, int, int]:
    """`(history, depth, reliability, durability)` of a profile, as the C extension takes it."""
    return (int(profile.history), int(profile.depth), int(profile.reliability),
            int(profile.durability))


def check_executor(name: str) -> str:
    """Return `name` if it is an executor of EXECUTORS, else raise ConfigError."""
    if name not in EXECUTORS:
        msg = f"parameter 'executor' must be one of {EXECUTORS}, got {name!r}"
        raise ConfigError(msg)
    return name


def make_executor(kind: str) -> Executor:
    """The executor `kind` names (one of EXECUTORS). Drive it with spin_once in a loop:
    EventsExecutor.spin() in rclpy 7.1.6 dispatches no callbacks here."""
    if check_executor(kind) == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return SingleThreadedExecutor()


def _spin(node: Node) -> None:
    """Spin `node` with the executor its `executor` parameter names (if it declares one)."""
    kind = node.get_parameter('executor').value if node.has_parameter('executor') else ''
    if kind != 'events':
        rclpy.spin(node)
        return
    executor = make_executor(kind)
    executor.add_node(node)
    while rclpy.ok():
        executor.spin_once(timeout_sec=0.5)


def node_arguments(name: str, doc: str | None, params: Sequence[Param],
                   args: list[str] | None = None) -> list[str]:
    """A node's command line: `--help` (its parameters, from `params`) and `--version` are
    answered, and exit 0, before ROS starts; anything else but ROS's own arguments (after
    `--ros-args`) ends with a usage error (exit 2). Returns the full command line for
    `rclpy.init`."""
    full = list(sys.argv if args is None else args)
    called = os.path.basename(full[0]) if full else ''
    prog = called if called and not called.endswith('.py') and called != '-c' else name
    node_parser(prog, summary_of(doc), params).parse_args(remove_ros_args(full)[1:])
    return full


def run_node(name: str, factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Init rclpy, build the node, spin until shutdown; 1 if the node cannot configure itself."""
    rclpy.init(args=args if args is not None else sys.argv)
    node: Node | None = None
    code = 0
    try:
        node = factory()
        _spin(node)
    except (ConfigError, BatteryFileError, FlightPlanError, RecordingError,
            FileNotFoundError) as err:
        rclpy.logging.get_logger(name).fatal(f'cannot start: {err}')
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
