"""bhm-evaluate: the offline run of the nodes' core, its files, metrics and errors."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bhm_nodes.core.battery import load_battery
from bhm_nodes.prognosis import EodDistribution
from bhm_nodes.evaluation.offline import prognostic_summary
from bhm_nodes.config.share import packaged_battery_file
from bhm_nodes.sim.truth import TruthCell, simulate_power
from bhm_nodes.tools.evaluate import main

SPEC_KEYS = {'voltage_rmse_v', 'soc_rmse', 'soc_max_abs_error', 'eod_true_s', 'eod_rel_error',
             'rul_rel_error'}


@pytest.fixture(scope='module')
def flight_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short flight from SOC 0.45 to past the cut-off, 10 Hz, with noise."""
    battery = load_battery(packaged_battery_file())
    rng = np.random.default_rng(21)
    cell = TruthCell(ocv=battery.model.ocv, capacity_ah=0.97 * battery.capacity_ah,
                     series=battery.series, initial_soc=0.45)
    power = np.repeat(rng.uniform(380.0, 520.0, 60), 50)
    truth = simulate_power(cell, power, 0.1)
    end = int(np.flatnonzero(truth['voltage_v'] <= battery.v_eod_v)[0]) + 20
    path = tmp_path_factory.mktemp('flight') / 'flight.csv'
    rows = ['time_s,voltage_v,current_a,soc_true']
    for k in range(end):
        rows.append(f'{truth["t_s"][k]:.1f},{truth["voltage_v"][k] + rng.normal(0, 0.02):.4f},'
                    f'{truth["current_a"][k] + rng.normal(0, 0.2):.3f},{truth["soc"][k]:.6f}')
    path.write_text('\n'.join(rows) + '\n')
    return path


def test_outputs_and_spec_metrics(flight_csv: Path, tmp_path: Path) -> None:
    out = tmp_path / 'ev'
    assert main([str(flight_csv), '--output', str(out), '--estimator', 'ukf', '--quiet',
                 '--period-s', '15.0']) == 0
    metrics = json.loads((out / 'metrics.json').read_text())
    assert SPEC_KEYS <= set(metrics)
    assert set(metrics['eod_rel_error']) == {'0.25', '0.5', '0.75'}
    assert metrics['soc_rmse'] < 0.05 and metrics['voltage_rmse_v'] < 0.1
    assert metrics['eod_true_s'] > 100.0
    assert all(v is not None and abs(v) < 0.5 for v in metrics['eod_rel_error'].values())
    header = (out / 'estimates.csv').read_text().splitlines()[0].split(',')
    assert {'time_s', 'soc', 'soc_std', 'voltage_pred_v'} <= set(header)
    preds = (out / 'predictions.csv').read_text().splitlines()
    assert len(preds) > 5 and preds[0].startswith('time_s,method')
    for name in ('soc.png', 'soc_error.png', 'rul.png'):
        assert (out / name).stat().st_size > 10_000


def test_compare_prints_one_table(flight_csv: Path, tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(flight_csv), '--output', str(tmp_path), '--compare', 'cc,ekf', '--quiet',
                 '--initial-soc', '0.55', '--methods', 'soc_slope_ema']) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:4] == ['method', 'end', 'SOC', '%']
    rows = {line.split()[0]: [float(v) for v in line.split()[1:]] for line in lines[1:3]}
    assert set(rows) == {'cc', 'ekf'}
    # Coulomb counting keeps the 10 % initial error; the EKF removes it.
    assert rows['cc'][2] > 8.0 and rows['ekf'][2] < 4.0
    assert (tmp_path / 'cc' / 'metrics.json').exists()


def test_recording_without_truth_or_cut_off(tmp_path: Path) -> None:
    csv = tmp_path / 'f.csv'
    csv.write_text('time_s,voltage_v,current_a\n' + '\n'.join(
        f'{0.1 * k:.1f},24.0,{-2.0 if k % 2 else -3.0}' for k in range(200)))
    out = tmp_path / 'ev'
    assert main([str(csv), '--output', str(out), '--quiet',
                 '--current-sign', 'discharge-negative']) == 0
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['soc_rmse'] is None and metrics['eod_true_s'] is None
    assert metrics['eod_rel_error'] == {'0.25': None, '0.5': None, '0.75': None}
    assert metrics['prognostics'] == {} and metrics['alpha'] == 0.3


@pytest.mark.parametrize('args, message', [
    (['--estimator', 'pf'], 'invalid choice'),
    (['--compare', 'cc,pf'], "unknown estimators ['pf']"),
    (['--battery', '/no/battery.yaml'], 'cannot read battery file'),
    (['--methods', 'magic'], 'unknown prognostic methods'),
])
def test_bad_arguments(flight_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                       args: list[str], message: str) -> None:
    try:
        code = main([str(flight_csv), '--output', str(tmp_path), '--quiet', *args])
    except SystemExit as exc:   # argparse's own errors
        code = int(exc.code or 0)
    assert code == 2
    assert message in capsys.readouterr().err


def test_a_bad_row_past_the_first_chunk_leaves_no_half_results(
        flight_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    from bhm_nodes.recordings import recording

    lines = flight_csv.read_text().splitlines()
    bad = tmp_path / 'bad.csv'
    bad.write_text('\n'.join(lines[:-5] + ['1e9,volts,2.0'] + lines[-5:]) + '\n')
    # Chunks of 100 rows: the bad row comes long after estimates were written.
    original = recording.iter_csv
    monkeypatch.setattr(recording, 'iter_csv',
                        lambda path, **kw: original(path, **dict(kw, chunk_rows=100)))
    out = tmp_path / 'ev'
    assert main([str(bad), '--output', str(out), '--quiet']) == 2
    assert f'bad.csv:{len(lines) - 4}: column voltage_v is not a number' in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == []


def test_unusable_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    csv = tmp_path / 'f.csv'
    csv.write_text('time_s,voltage_v,current_a\n0,nan,1\n1,nan,1\n')
    assert main([str(csv), '--output', str(tmp_path / 'o'), '--quiet']) == 2
    assert 'no usable sample (first problem: non-finite sample' in capsys.readouterr().err


PROGNOSTIC_KEYS = {'alpha', 'n_predictions', 'alpha_lambda', 'relative_accuracy',
                   'cumulative_relative_accuracy', 'fraction_within_alpha',
                   'prognostic_horizon_s', 'prognostic_horizon_start_s',
                   'prognostic_horizon_cone_s', 'calibration'}


def _predictions(eod_true: float, t0: float, *, shift: float = 0.0,
                 half_width: float = 5.0) -> list[EodDistribution]:
    """One prediction every 60 s: EOD = truth + shift x RUL, bounds +/- half_width."""
    rows = []
    for t in np.arange(60.0, eod_true, 60.0):
        eod = eod_true + shift * (eod_true - t)
        rows.append(EodDistribution(
            t_s=t0 + t, method='unscented', criterion='voltage', eod_mean_s=t0 + eod,
            eod_median_s=t0 + eod, eod_lower_s=t0 + max(eod - half_width, t),
            eod_upper_s=t0 + eod + half_width, eod_std_s=half_width / 2, n_simulations=27,
            n_reached=27, reached_probability=1.0, horizon_s=3600.0, bounds='sigma',
            bounds_probability=0.95))
    return rows


def test_prognostic_summary_on_the_truth() -> None:
    # Predictions exactly on the truth: every test passes, the bounds always hold it.
    rows = _predictions(1217.0, t0=1000.0)
    out = prognostic_summary(rows, 'unscented', t0_s=1000.0, eod_true_s=1217.0)
    assert set(out) == PROGNOSTIC_KEYS
    assert out['n_predictions'] == 20 and out['alpha'] == 0.3
    assert all(p['within'] for p in out['alpha_lambda'].values())
    assert out['alpha_lambda']['0.5']['t_pred_s'] == 600.0          # last one before 608.5 s
    assert out['alpha_lambda']['0.5']['rul_true_s'] == pytest.approx(617.0)
    assert out['relative_accuracy'] == {'0.25': 1.0, '0.5': 1.0, '0.75': 1.0}
    assert out['cumulative_relative_accuracy'] == 1.0 and out['fraction_within_alpha'] == 1.0
    assert out['calibration'] == 1.0
    assert out['prognostic_horizon_s'] == pytest.approx(1217.0 - 60.0)
    assert out['prognostic_horizon_cone_s'] == pytest.approx(1217.0 - 60.0)


def test_prognostic_summary_outside_the_cone() -> None:
    # 40 % of the RUL late: outside the 0.3 cone everywhere, and outside its +/-5 s bounds.
    rows = _predictions(1217.0, t0=0.0, shift=0.4)
    out = prognostic_summary(rows, 'unscented', t0_s=0.0, eod_true_s=1217.0)
    assert not any(p['within'] for p in out['alpha_lambda'].values())
    assert out['alpha_lambda']['0.25']['relative_error'] == pytest.approx(0.4)
    assert out['relative_accuracy']['0.75'] == pytest.approx(0.6)
    assert out['fraction_within_alpha'] == 0.0 and out['calibration'] == 0.0
    assert out['prognostic_horizon_cone_s'] is None
    # A wider cone takes them in; bounds as wide as the error hold the truth.
    wide = prognostic_summary(_predictions(1217.0, t0=0.0, shift=0.4, half_width=1217.0),
                              'unscented', t0_s=0.0, eod_true_s=1217.0, alpha=0.45)
    assert all(p['within'] for p in wide['alpha_lambda'].values())
    assert wide['calibration'] == 1.0 and wide['alpha'] == 0.45


def test_prognostic_summary_without_predictions() -> None:
    out = prognostic_summary([], 'unscented', t0_s=0.0, eod_true_s=700.0)
    assert out['n_predictions'] == 0
    assert out['alpha_lambda']['0.25']['within'] is False
    assert out['alpha_lambda']['0.25']['t_pred_s'] is None
    assert out['calibration'] is None and out['prognostic_horizon_s'] is None


def test_prognostics_in_metrics_json(flight_csv: Path, tmp_path: Path) -> None:
    out = tmp_path / 'ev'
    methods = 'unscented,voltage_sim_mean_power,soc_slope_ema'
    assert main([str(flight_csv), '--output', str(out), '--quiet', '--period-s', '20.0',
                 '--methods', methods, '--alpha', '0.25']) == 0
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['alpha'] == 0.25
    assert set(metrics['prognostics']) == set(methods.split(','))
    rows = [line.split(',') for line in (out / 'predictions.csv').read_text().splitlines()[1:]]
    for method, summary in metrics['prognostics'].items():
        assert set(summary) == PROGNOSTIC_KEYS and summary['alpha'] == 0.25
        ours = [r for r in rows if r[1] == method and float(r[0]) < metrics['eod_true_s']]
        assert summary['n_predictions'] == len(ours) > 5
        assert set(summary['alpha_lambda']) == {'0.25', '0.5', '0.75'}
        # The same alpha-lambda test, recomputed from predictions.csv.
        for key, point in summary['alpha_lambda'].items():
            lam_t = float(key) * metrics['eod_true_s']
            last = [r for r in ours if float(r[0]) <= lam_t][-1]
            # The point prediction is the median (eod_median_s, the last column).
            rul = float(last[11]) - float(last[0])
            rel = (rul - float(last[7])) / float(last[7])
            assert point['relative_error'] == pytest.approx(rel, abs=1e-5)
            assert point['within'] == (abs(rel) <= 0.25)
        inside = [float(r[4]) <= metrics['eod_true_s'] <= float(r[5]) for r in ours]
        assert summary['calibration'] == pytest.approx(sum(inside) / len(inside))


def test_bad_alpha(flight_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(flight_csv), '--output', str(tmp_path), '--quiet', '--alpha', '1.5']) == 2
    assert 'alpha must be in (0, 1), got 1.5' in capsys.readouterr().err


def _namespaced_bag(csv: Path, bag: Path, namespace: str) -> Path:
    """The flight of `csv` as a run recorded in `namespace` (as bhm-demo's /b1): the sensor on
    <ns>/battery/state, the truth on <ns>/truth/battery_state, nothing at the top level."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from bhm_nodes.recordings.recording import BATTERY_STATE, typestore
    from bhm_nodes.sim.output import START_NS, battery_state

    data = np.loadtxt(csv, delimiter=',', skiprows=1)[:400]   # 40 s: enough to score
    store = typestore()
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        sensor = writer.add_connection(f'{namespace}/battery/state', BATTERY_STATE,
                                       typestore=store)
        truth = writer.add_connection(f'{namespace}/truth/battery_state', BATTERY_STATE,
                                      typestore=store)
        for t, v, i, soc in data:
            stamp_ns = START_NS + int(round(t * 1e9))
            for conn, percentage in ((sensor, float('nan')), (truth, soc)):
                msg = battery_state(store, stamp_ns * 1e-9, v, i, percentage, 6.0)
                writer.write(conn, stamp_ns, store.serialize_cdr(msg, BATTERY_STATE))
    return bag


def test_namespaced_bag_is_scored(flight_csv: Path, tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str],
                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """A run recorded in a namespace (bhm-demo's bag) is scored against its truth: the battery
    topic is found, and the truth beside it, or the one --truth-topic names."""
    from bhm_nodes.recordings.recording import RecordingError, read_recording
    from bhm_nodes.tools import evaluate as tool

    monkeypatch.setattr(tool, 'plot', lambda *args, **kwargs: [])   # seconds, not under test
    bag = _namespaced_bag(flight_csv, tmp_path / 'bag', '/b1')
    assert main([str(bag), '--output', str(tmp_path / 'out'), '--quiet', '--estimator', 'cc',
                 '--methods', 'soc_slope_ema', '--period-s', '30.0']) == 0
    out = capsys.readouterr().out
    assert 'cc: SOC RMSE ' in out and 'SOC RMSE - %' not in out, out
    rmse = json.loads((tmp_path / 'out' / 'metrics.json').read_text())['soc_rmse']
    assert 0.0 < rmse < 0.05
    found = read_recording(bag, topic=None)
    named = read_recording(bag, topic='/b1/battery/state',
                           truth_topic='/b1/truth/battery_state')
    assert found.soc_true is not None and named.soc_true is not None
    np.testing.assert_array_equal(found.soc_true, named.soc_true)
    assert np.isfinite(found.soc_true).all()
    with pytest.raises(RecordingError, match="truth topic '/truth/battery_state' is not in"):
        read_recording(bag, topic=None, truth_topic='/truth/battery_state')
    assert main([str(bag), '--output', str(tmp_path / 'o2'), '--truth-topic', '/nope']) == 2
    err = capsys.readouterr().err
    assert "truth topic '/nope' is not in the bag" in err and 'Traceback' not in err


def _flight_then(tmp_path: Path, name: str, end_power_w: float) -> Path:
    """Five minutes of flight, then three minutes at `end_power_w` (0: a rest, < 0: a charge)."""
    battery = load_battery(packaged_battery_file())
    cell = TruthCell(ocv=battery.model.ocv, capacity_ah=battery.capacity_ah,
                     series=battery.series, initial_soc=0.6)
    power = np.concatenate([np.full(300, 450.0), np.full(180, end_power_w)])
    truth = simulate_power(cell, power, 1.0)   # 1 Hz: cheap, predictions every 10 s all the same
    path = tmp_path / f'{name}.csv'
    rows = ['time_s,voltage_v,current_a,soc_true']
    rows += [f'{t:.1f},{v:.4f},{i:.3f},{s:.6f}' for t, v, i, s in zip(
        truth['t_s'], truth['voltage_v'], truth['current_a'], truth['soc'])]
    path.write_text('\n'.join(rows) + '\n')
    return path


@pytest.mark.parametrize('end_power_w', [0.0, -300.0], ids=['rest', 'charge'])
def test_recording_ending_in_a_rest_or_a_charge(tmp_path: Path, end_power_w: float) -> None:
    csv = _flight_then(tmp_path, 'flight', end_power_w)
    out = tmp_path / 'ev'
    assert main([str(csv), '--output', str(out), '--quiet']) == 0
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['samples'] == 480 and metrics['soc_rmse'] < 0.05
    assert len((out / 'estimates.csv').read_text().splitlines()) == 481
    assert len((out / 'predictions.csv').read_text().splitlines()) > 10
    assert (out / 'rul.png').stat().st_size > 10_000


def test_a_plot_that_fails_is_skipped_with_a_warning(
        flight_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    import bhm_nodes.tools.evaluate as tool

    def broken(*_: object) -> None:
        raise ValueError('no way')
    monkeypatch.setattr(tool, 'plot_rul', broken)
    out = tmp_path / 'ev'
    assert main([str(flight_csv), '--output', str(out), '--quiet']) == 0
    assert 'warning: rul.png not drawn: ValueError: no way' in capsys.readouterr().err
    assert not (out / 'rul.png').exists() and (out / 'soc.png').exists()
    assert json.loads((out / 'metrics.json').read_text())['eod_true_s'] > 100.0


def test_output_under_a_file_is_one_line(flight_csv: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / 'file').write_text('')
    assert main([str(flight_csv), '--output', str(tmp_path / 'file' / 'ev'), '--quiet']) == 2
    err = capsys.readouterr().err
    assert err.startswith('bhm-evaluate: cannot write the results: Not a directory')
    assert len(err.splitlines()) == 1


def test_chunks_evaluate_as_the_whole_recording(flight_csv: Path) -> None:
    """The stream of chunks gives the metrics of the whole recording, and the plot series
    stays within its limit, evenly thinned."""
    from bhm_nodes.evaluation.offline import EvaluationConfig, evaluate
    from bhm_nodes.recordings.recording import iter_recording, read_recording

    battery = load_battery(packaged_battery_file())
    whole = evaluate(read_recording(flight_csv), battery, EvaluationConfig())
    chunks = list(iter_recording(flight_csv, chunk_rows=333))
    assert len(chunks) > 3 and max(len(c) for c in chunks) == 333
    streamed = evaluate(iter(chunks), battery, EvaluationConfig(), keep_estimates=False,
                        series_points=100)
    assert streamed.metrics == whole.metrics and streamed.estimates == []
    assert whole.metrics['soc_rmse'] == pytest.approx(float(np.sqrt(np.mean(
        (np.array([e.soc for e in whole.estimates]) - whole.soc_true) ** 2))), rel=1e-12)
    t = np.array(streamed.series.t_s)
    assert 50 <= len(t) <= 100 and np.ptp(np.diff(t)) < 1e-6 * np.ptp(t)
    assert t[0] == whole.estimates[0].t_s
