"""What every executable of the package shares: `--help` with the defaults, `--version`, a
progress bar on stderr, and bad input ending with one line on stderr and exit code 2.

ROS-free: the nodes use it too (`bhm_nodes.ros.common.node_arguments`), to answer `--help` and
`--version` before ROS starts; a node's help lists its ROS parameters from the same table of
declarations the node declares them from.
"""
from __future__ import annotations

import argparse
import re
import sys
from typing import Any, Callable, NoReturn, Protocol, Sequence, TextIO

PACKAGE = 'bhm_nodes'


def package_version() -> str:
    """The installed package's version, else the one of package.xml (a source checkout)."""
    import importlib.metadata   # not at import: a node starts without it

    try:
        return importlib.metadata.version(PACKAGE)
    except importlib.metadata.PackageNotFoundError:
        pass
    from bhm_nodes.config.share import share_dirs
    for base in share_dirs():
        xml = base / 'package.xml'
        if xml.is_file():
            found = re.search(r'<version>\s*([^<\s]+)\s*</version>', xml.read_text('utf-8'))
            if found:
                return found.group(1)
    return 'unknown'


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """The description as written, and `(default: ...)` after every option that has one
    (unless its help already says what the default is)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ''
        default = action.default
        if ('%(default)' in text or 'default' in text.lower() or not action.option_strings
                or action.nargs == 0 or default in (None, argparse.SUPPRESS) or default == []):
            return text
        return f'{text} (default: %(default)s)' if text else '(default: %(default)s)'


class _Version(argparse.Action):
    """`--version`: the version is looked up when asked for (a node starts without it)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 default: Any = argparse.SUPPRESS, help: str | None = None) -> None:
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> NoReturn:
        print(f'{parser.prog} {package_version()} ({PACKAGE})')
        parser.exit()


def make_parser(prog: str, description: str, *, epilog: str | None = None
                ) -> argparse.ArgumentParser:
    """An argument parser with `--version` and the defaults shown in `--help`."""
    parser = argparse.ArgumentParser(prog=prog, description=description, epilog=epilog,
                                     formatter_class=HelpFormatter)
    parser.add_argument('--version', action=_Version,
                        help="show the package's version and exit")
    return parser


def summary_of(doc: str | None) -> str:
    """The first paragraph of a module docstring, as a parser's description."""
    return (doc or '').strip().split('\n\n')[0]


def add_progress_option(parser: argparse.ArgumentParser) -> None:
    """`--quiet` / `--no-progress` (the same switch): no progress bar (there is none either
    when stderr is not a terminal)."""
    parser.add_argument('--quiet', '--no-progress', dest='progress', action='store_false',
                        help='no progress bar on stderr (none either when stderr is not a '
                        'terminal)')


def progress_bar(*, enabled: bool, total: float | None, desc: str, unit: str,
                 stream: TextIO | None = None) -> Any:
    """A tqdm bar on stderr (`stream`), shown when `enabled` (not `--quiet`) and stderr is a
    terminal; it never writes to stdout, which users and tests parse. A context manager."""
    from tqdm import tqdm

    out = sys.stderr if stream is None else stream
    shown = enabled and out.isatty()
    # Every update drawn (few come: per leg, per fit round, per 1000 samples), the last too.
    return tqdm(total=total, desc=desc, unit=unit, file=out, disable=not shown, leave=False,
                dynamic_ncols=True, miniters=1, mininterval=0.0)


def run_cli(prog: str, parser: argparse.ArgumentParser,
            run: Callable[[argparse.Namespace], int], errors: tuple[type[BaseException], ...],
            argv: list[str] | None) -> int:
    """Parse `argv`, call `run`; an error of `errors` prints `prog: error: ...` and returns 2."""
    args = parser.parse_args(argv)
    try:
        return run(args)
    except errors as err:
        text = ' '.join(str(err).split())
        print(f'{prog}: error: {text}', file=sys.stderr)
        return 2


class Parameter(Protocol):
    """A node's declared ROS parameter, as `bhm_nodes.ros.common.Param` holds it."""

    name: str
    default: Any
    description: str
    low: float | None
    high: float | None


def _ros_type(value: Any) -> str:
    if isinstance(value, bool):
        return 'bool'
    if isinstance(value, int):
        return 'integer'
    if isinstance(value, float):
        return 'double'
    if isinstance(value, (list, tuple)):
        return f'{_ros_type(value[0]) if value else "string"} array'
    return 'string'


def _yaml_value(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return repr(value) if value == '' or ' ' in value else value
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_yaml_value(v) for v in value) + ']'
    return repr(value)


def parameters_help(params: Sequence[Parameter], *, width: int = 99) -> str:
    """The parameters of a node, each with its type, default, range and description."""
    import textwrap

    lines = [textwrap.fill('ROS parameters (set with --ros-args -p NAME:=VALUE or '
                           '--params-file FILE; write doubles with a decimal point):',
                           width=width)]
    for p in params:
        extra = f', {_yaml_value(p.low)} to {_yaml_value(p.high)}' if (
            p.low is not None and p.high is not None and not isinstance(p.default, bool)) else ''
        head = f'{p.name} ({_ros_type(p.default)}, default {_yaml_value(p.default)}{extra})'
        lines.append(textwrap.fill(f'{head}: {p.description}', width=width,
                                   initial_indent='  ', subsequent_indent='      '))
    return '\n'.join(lines)


def node_parser(prog: str, description: str, params: Sequence[Parameter]
                ) -> argparse.ArgumentParser:
    """The parser of a node's own arguments (`--help`, `--version`; ROS's are removed first):
    its help lists the node's ROS parameters."""
    epilog = (parameters_help(params) + '\n\nROS arguments follow --ros-args (e.g. -r '
              '__ns:=/b1 -r __node:=NAME --log-level debug).')
    parser = make_parser(prog, description, epilog=epilog)
    parser.usage = f'{prog} [-h] [--version] [--ros-args ROS_ARGUMENTS ...]'
    return parser

