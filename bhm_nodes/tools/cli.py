"""What the command-line tools share: bad input ends with one line on stderr and exit code 2."""
from __future__ import annotations

import argparse
import sys
from typing import Callable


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
