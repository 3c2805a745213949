"""Where the package's shared files are: installed (share/bhm_nodes) or in the source tree."""
from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = 'bhm_nodes'
DEFAULT_BATTERY = 'battery_paper000_6s.yaml'
SAMPLE_BAG = 'sample_flight'


def share_dirs() -> list[Path]:
    """Candidate share directories, most specific first."""
    dirs = [Path(p) / 'share' / PACKAGE
            for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    dirs.append(Path(sys.prefix) / 'share' / PACKAGE)
    dirs.append(Path(__file__).resolve().parents[2])  # the source tree (editable installs)
    return dirs


def share_file(*parts: str) -> Path:
    """Return the first existing `share/bhm_nodes/<parts>`; raise FileNotFoundError if none."""
    for base in share_dirs():
        path = base.joinpath(*parts)
        if path.exists():
            return path
    msg = f'{"/".join(parts)} not found in {[str(d) for d in share_dirs()]}'
    raise FileNotFoundError(msg)


def packaged_battery_file() -> Path:
    """The default battery preset (paper 000's 6S 6 Ah pack)."""
    return share_file('config', DEFAULT_BATTERY)


def sample_bag() -> Path:
    """The shipped sample flight bag."""
    return share_file('bags', SAMPLE_BAG)
