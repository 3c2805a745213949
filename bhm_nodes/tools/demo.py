"""`bhm-demo` (`make demo`): the sample flight through the real graph, recorded and summarized.

Starts `config/launch_sample.yaml` with `bhm-launch`'s machinery on a private ROS domain
(sensor_replay at 20x real time, estimator, prognoser, recorder, in namespace /b1), waits for
the replay to end, then reads the recorded bag and prints the SOC error against the truth and
the EOD predictions against the true EOD.
"""
from __future__ import annotations

import os
import random
import sys
import time
from pathlib import Path

from bhm_nodes.core.battery import load_battery
from bhm_nodes.core.estimators import ESTIMATOR_NAMES
from bhm_nodes.recordings.recording import RecordingError
from bhm_nodes.config.share import packaged_battery_file, share_file
from bhm_nodes.evaluation.bag_summary import summarize_bag
from bhm_nodes.tools.cli import make_parser, summary_of
from bhm_nodes.tools.launch import DescriptionError, load_description, run


def main(argv: list[str] | None = None) -> int:
    """Run the demo; 0 when the graph ran and the run could be summarized."""
    parser = make_parser('bhm-demo', summary_of(__doc__) + '\n\n' + __doc__.split('\n\n')[1])
    parser.add_argument('--output', type=Path, default=None,
                        help='run directory (default: runs/demo-<date>-<time>)')
    parser.add_argument('--rate', type=float, default=20.0,
                        help='replay speed factor (1.0 = real time)')
    parser.add_argument('--estimator', default='ekf', choices=ESTIMATOR_NAMES,
                        help='estimation method of the estimator node')
    args = parser.parse_args(argv)
    run_dir = args.output or Path('runs') / time.strftime('demo-%Y%m%d-%H%M%S')
    run_dir.mkdir(parents=True, exist_ok=True)
    bag = run_dir / 'bag'
    # A private ROS domain on loopback, so a demo never meets another run's topics.
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(120, 220)))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_HOME', str((run_dir / 'ros_home').resolve()))
    overrides = [f'recorder.output={bag.resolve()}', f'replay.rate={float(args.rate)}',
                 f'estimator.estimator={args.estimator}']
    try:
        desc = load_description(share_file('config', 'launch_sample.yaml'), overrides)
    except DescriptionError as err:
        print(f'bhm-demo: {err}', file=sys.stderr)
        return 2
    print(f'bhm-demo: replaying the sample flight at {args.rate:g}x on ROS domain '
          f'{os.environ["ROS_DOMAIN_ID"]}, recording to {bag}', flush=True)
    started = time.monotonic()
    status = run(desc)
    elapsed = time.monotonic() - started
    if status != 0:
        print(f'bhm-demo: the graph failed (exit status {status})', file=sys.stderr)
        return status
    battery = load_battery(packaged_battery_file())
    try:
        summary = summarize_bag(bag, namespace='/b1', v_eod_v=battery.v_eod_v)
    except RecordingError as err:
        print(f'bhm-demo: {err}', file=sys.stderr)
        return 1
    print(f'\n=== bhm-demo summary ({elapsed:.0f} s wall time; run in {run_dir}) ===')
    print(summary.format())
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
