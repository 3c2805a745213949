"""Identification inputs: segmentation, file formats (CSV recording, bag, Arbin) and bad input."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bhm_nodes.models import RcModel
from bhm_nodes.models.ocv import TableOcv
from bhm_nodes.identify import segment as seg
from bhm_nodes.identify.hppc import IdentifyConfig, identify_hppc
from bhm_nodes.identify.ocv_fit import isotonic, monotone_table
from bhm_nodes.identify.protocol import HppcProtocol, simulate_protocol
from bhm_nodes.identify.rc_fit import linear_recursion
from bhm_nodes.identify.readers import detect_format, read_test_file
from bhm_nodes.identify.segment import HppcError
from bhm_nodes.recordings.recording import Recording

CAPACITY_AH = 2.0
OCV = TableOcv((-0.05, 0.0, 0.5, 1.0, 1.05), (3.0, 3.4, 3.75, 4.15, 4.3))


def cell() -> RcModel:
    return RcModel.from_parameters(ocv=OCV, r0_ohm=0.04, r1_ohm=0.02, c1_f=1000.0,
                         capacity_ah=CAPACITY_AH)


def small_hppc(seed: int = 0, **protocol: object) -> Recording:
    """A quick 4-level HPPC (30 % steps, 10 min rests, coarse logging)."""
    settings: dict[str, object] = {
        'capacity_ah': CAPACITY_AH, 'soc_step': 0.3, 'min_soc': 0.1, 'rest_s': 600.0,
        'charge_from_soc': None, 'dt_pulse_s': 0.5, 'dt_step_s': 10.0, 'dt_rest_s': 30.0,
        'v_cut_v': 3.1}
    settings.update(protocol)
    return simulate_protocol(cell(), HppcProtocol(**settings),  # type: ignore[arg-type]
                             rng=np.random.default_rng(seed), voltage_noise_v=2e-4)


def config(**kw: Any) -> IdentifyConfig:
    return IdentifyConfig(capacity_ah=CAPACITY_AH, model='thevenin', **kw)


def test_segmentation_finds_the_protocol() -> None:
    rec = small_hppc()
    t, v, i = rec.time_s, rec.voltage_v, rec.current_a
    cfg = seg.SegmentConfig()
    rest_a, jump_a = seg.thresholds(i, CAPACITY_AH, cfg)
    segments = seg.segment_record(t, i, rest_current_a=rest_a, jump_current_a=jump_a)
    soc = seg.soc_trace(t, i, [0], CAPACITY_AH, None)
    pulses = seg.find_pulses(t, i, segments, soc, CAPACITY_AH, cfg)
    # 4 levels x (3C discharge, 2.25C charge).
    assert [p.kind for p in pulses] == ['discharge', 'charge'] * 4
    assert all(abs(p.duration_s - 10.0) < 1e-6 for p in pulses)
    assert [round(p.current_a / CAPACITY_AH, 2) for p in pulses[:2]] == [3.0, -2.25]
    levels = seg.group_levels(pulses, segments, cfg)
    assert [len(lv) for lv in levels] == [2, 2, 2, 2]
    assert np.allclose([lv[0].soc for lv in levels], [1.0, 0.7, 0.4, 0.1], atol=1e-3)


def test_partial_first_interval_does_not_split_a_pulse() -> None:
    t = np.arange(0.0, 40.0, 1.0)
    i = np.zeros_like(t)
    i[10] = 3.0            # the step began between samples 9 and 10
    i[11:20] = 5.0
    segments = seg.segment_record(t, i, rest_current_a=0.05, jump_current_a=0.2)
    assert [s.kind for s in segments] == ['rest', 'discharge', 'rest']


def test_isotonic_and_monotone_table() -> None:
    fitted, blocks = isotonic(np.array([1.0, 3.0, 2.0, 4.0]), np.ones(4))
    assert fitted.tolist() == [1.0, 2.5, 2.5, 4.0]
    assert blocks == [[0], [1, 2], [3]]
    table, residual = monotone_table(np.array([0.2, 0.4, 0.5, 0.8]),
                                     np.array([3.5, 3.7, 3.69, 4.0]))
    assert table.soc[0] == 0.0 and table.soc[-1] == 1.0
    assert table.extrapolated_low and table.extrapolated_high
    assert np.all(np.diff(table.voltage_v) > 0) and np.all(np.diff(table.soc) > 0)
    # The unpooled points are knots; the pooled pair became one knot at its mean.
    assert residual[[0, 3]] == pytest.approx([0.0, 0.0], abs=1e-12)
    assert 0.0 < np.abs(residual[1:3]).max() < 0.05


def test_linear_recursion_matches_a_loop() -> None:
    rng = np.random.default_rng(3)
    a = np.exp(-rng.choice([0.25, 1.0, 10.0, 300.0], size=500) / 0.7)
    u = rng.normal(size=(500, 3))
    expected = np.zeros((500, 3))
    y = np.full(3, 0.5)
    for k in range(500):
        y = a[k] * y + u[k]
        expected[k] = y
    assert np.allclose(linear_recursion(a, u, 0.5), expected, atol=1e-9)


# --- bad input ---------------------------------------------------------------------------------

def test_no_pulses() -> None:
    t = np.concatenate([np.arange(0, 600, 60.0), np.arange(600, 4200, 10.0),
                        np.arange(4200, 6000, 60.0)])
    i = np.where((t > 600) & (t <= 4200), 1.0, 0.0)
    v = 4.1 - 0.0002 * np.cumsum(i) - 0.04 * i
    with pytest.raises(HppcError, match='no HPPC pulses found: expected current steps of at most'
                                        r' 60 s .* found 2 rests and 1 current steps'):
        identify_hppc(Recording(t, v, i), config())


def test_too_few_soc_levels() -> None:
    rec = small_hppc(soc_step=0.45, min_soc=0.5)
    with pytest.raises(HppcError, match=r'too few SOC levels: found 2 with discharge pulses '
                                        r'\(at SOC 1.00, 0.5\d\).* need at least 3'):
        identify_hppc(rec, config())
    assert len(identify_hppc(rec, config(min_levels=2)).levels) == 2


def test_non_monotonic_time() -> None:
    rec = small_hppc()
    t = rec.time_s.copy()
    t[100], t[101] = t[101], t[100]
    with pytest.raises(HppcError, match=r'time is not strictly increasing: it goes backwards at '
                                        r'sample 101 .* expected increasing time stamps'):
        identify_hppc(Recording(t, rec.voltage_v, rec.current_a), config())
    t = rec.time_s.copy()
    t[50] = t[49]
    with pytest.raises(HppcError, match='it repeats at sample 50'):
        identify_hppc(Recording(t, rec.voltage_v, rec.current_a), config())


def test_wrong_current_sign() -> None:
    rec = small_hppc()
    with pytest.raises(HppcError, match=r'wrong current sign: at \d+ of \d+ steps from or to rest '
                                        r'the voltage rises when the discharge current rises'):
        identify_hppc(Recording(rec.time_s, rec.voltage_v, -rec.current_a), config())


def test_no_full_charge() -> None:
    rec = small_hppc()
    keep = rec.time_s > 700.0  # starts inside the first pulse train, not at rest from full
    cut = Recording(rec.time_s[keep], rec.voltage_v[keep], rec.current_a[keep])
    with pytest.raises(HppcError, match='no full charge found'):
        identify_hppc(cut, config())
    ident = identify_hppc(cut, config(initial_soc=0.98))
    assert ident.levels[0].soc < 0.98


def test_too_few_long_rests_for_the_ocv() -> None:
    rec = small_hppc(rest_s=300.0)
    with pytest.raises(HppcError, match='too few long rests for the OCV'):
        identify_hppc(rec, config())
    seg_cfg = seg.SegmentConfig(ocv_rest_s=250.0)
    assert identify_hppc(rec, config(segment=seg_cfg)).ocv.used_points >= 4


# --- formats -----------------------------------------------------------------------------------

def write_spec_csv(path: Path, rec: Recording, *, sign: float = 1.0) -> Path:
    rows = ['time_s,voltage_v,current_a,temperature_c']
    rows += [f'{t:.4f},{v:.6f},{sign * i:.6f},25.0'
             for t, v, i in zip(rec.time_s, rec.voltage_v, rec.current_a)]
    path.write_text('\n'.join(rows) + '\n', encoding='utf-8')
    return path


def lagged_current(t: np.ndarray, i: np.ndarray, lag_s: float = 1.1) -> np.ndarray:
    """A filtered reading of the discharge current (first-order lag), as BTC's Arbin logs."""
    logged = np.zeros_like(i)
    for k in range(1, i.size):
        if i[k] == 0.0:
            continue
        a = np.exp(-(t[k] - t[k - 1]) / lag_s)
        logged[k] = a * logged[k - 1] + (1 - a) * i[k] if i[k] > 0 else i[k]
    return logged


def write_arbin_csv(path: Path, rec: Recording, *, lag_s: float = 1.1) -> Path:
    """A BTC-style Arbin export: BOM, discharge-negative, cumulative Ah counters, and a logged
    current that lags the true one by a first-order filter on steps from rest."""
    t, v, i = rec.time_s, rec.voltage_v, rec.current_a
    q = np.concatenate([[0.0], np.cumsum(np.diff(t) * i[1:])]) / 3600.0
    dis = np.concatenate([[0.0], np.cumsum(np.diff(t) * np.maximum(i[1:], 0))]) / 3600.0
    step = np.cumsum(np.concatenate([[1], np.abs(np.diff(np.sign(np.round(i, 3)))) > 0]))
    logged = lagged_current(t, i, lag_s)
    header = ('\ufeffData_Point,Date_Time,Test_Time(s),Step_Time(s),Cycle_Index,Step_Index,'
              'Current(A),Voltage(V),Charge_Capacity(Ah),Discharge_Capacity(Ah),'
              'Aux_Temperature_1(C)')
    rows = [header]
    for k in range(t.size):
        rows.append(f'{k + 1},2022/01/24 09:47:54,{t[k]:.4f},0,1,{step[k]},{-logged[k]:.6f},'
                    f'{v[k]:.6f},{dis[k] - q[k]:.7f},{dis[k]:.7f},25.0')
    path.write_text('\n'.join(rows) + '\n', encoding='utf-8')
    return path


def test_arbin_export_is_detected_and_its_lagging_current_rebuilt(tmp_path: Path) -> None:
    rec = small_hppc(dt_pulse_s=0.25)
    rec = Recording(rec.time_s, rec.voltage_v, np.where(np.abs(rec.current_a) < 1e-9, 0.0,
                                                        rec.current_a))
    path = write_arbin_csv(tmp_path / 'test_Wb_1.CSV', rec)
    assert detect_format(path) == 'arbin'
    got = read_test_file(path)
    assert any('lags the Ah counters' in w and 'tau = 1.10 s' in w for w in got.warnings)
    pulse = rec.current_a > 5.0
    assert np.abs(got.current_a[pulse] - rec.current_a[pulse]).max() < 0.02 * 6.0
    ident = identify_hppc(got, config())
    assert ident.levels[1].r0_ohm == pytest.approx(0.04, rel=0.02)
    # Without the counters the lag cannot be told from a slow current: used as logged, with a
    # warning from the pulse analysis.
    lagged = Recording(rec.time_s, rec.voltage_v, lagged_current(rec.time_s, rec.current_a))
    plain = read_test_file(write_spec_csv(tmp_path / 'plain.csv', lagged))
    assert not plain.warnings
    assert any('lagging (filtered) current' in n for n in identify_hppc(plain, config()).notes)
    assert not any('lagging' in n for n in ident.notes)


def test_spec_csv_and_bag_give_the_same_identification(tmp_path: Path) -> None:
    from bhm_nodes.tools.make_sample_bag import write_bag

    rec = small_hppc()
    from_csv = identify_hppc(read_test_file(write_spec_csv(tmp_path / 'h.csv', rec)), config())
    data = {'t_s': rec.time_s, 'voltage_v': rec.voltage_v, 'current_a': rec.current_a,
            'voltage_true_v': rec.voltage_v, 'current_true_a': rec.current_a,
            'soc_true': np.clip(rec.soc_true, 0, 1), 'capacity_ah': np.array(CAPACITY_AH)}
    write_bag(tmp_path / 'bag', data)
    from_bag = identify_hppc(read_test_file(tmp_path / 'bag'), config())
    assert [lv.r0_ohm for lv in from_bag.levels] == pytest.approx(
        [lv.r0_ohm for lv in from_csv.levels], rel=1e-4)


def test_identify_package_imports_no_ros() -> None:
    code = ('import sys\n'
            'import bhm_nodes.identify.hppc, bhm_nodes.identify.plot, bhm_nodes.tools.identify\n'
            "bad = sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy'\n"
            "             or m.split('.')[0].endswith('_msgs'))\n"
            'print(",".join(bad))\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == ''
