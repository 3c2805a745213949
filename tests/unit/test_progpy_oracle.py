"""NASA ProgPy's `BatteryCircuit` as an independent oracle for `NasaCircuitModel`.

ProgPy parameterizes the same circuit differently:
`Cb = Cbp0 s^3 + Cbp1 s^2 + Cbp2 s + Cbp3`, `Rcp = Rcp0 + Rcp1 exp(Rcp2 (1 - s))`, a constant
`Ccp`, and a thermal state `tb` that no other state or output depends on. Mapped exactly:
`ccb0..3 = Cbp3, Cbp2, Cbp1, Cbp0`; `rcp1 = Rcp1 exp(Rcp2)`, `rcp2 = -Rcp2`;
`ccp0 = Ccp`, `ccp1 = ccp2 = 0`. Both define `SOC = (CMax - qMax + qb)/CMax`, which is eq 1.
ProgPy's own integrator is run (RK4 at 0.2 s, its accurate option) on its own default cell.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from bhm_nodes.models import NasaCircuitModel, simulate
from tests.unit.model_references import drone_legs

# progpy's rk4 and euler integrators iterate over its state containers, which warns (1.9.0).
pytestmark = pytest.mark.filterwarnings(
    'ignore:In a future version, iteration will iterate through values instead of keys'
    ':DeprecationWarning')

PROGPY_DT_S = 0.2


def nasa_from_progpy(p: dict) -> NasaCircuitModel:
    """Our model with ProgPy `BatteryCircuit` parameters, mapped exactly."""
    return NasaCircuitModel(
        qmax_c=p['qMax'], cmax_c=p['CMax'],
        ccb0_f=p['Cbp3'], ccb1_f=p['Cbp2'], ccb2_f=p['Cbp1'], ccb3_f=p['Cbp0'],
        rs_ohm=p['Rs'], cs_f=p['Cs'],
        rcp0_ohm=p['Rcp0'], rcp1_ohm=p['Rcp1'] * math.exp(p['Rcp2']), rcp2=-p['Rcp2'],
        ccp0_f=p['Ccp'], ccp1_f=0.0, ccp2=0.0,
        rp_ohm=p['Rp'])


@pytest.fixture(scope='module')
def progpy_run() -> dict:
    """One full discharge of ProgPy's default cell under a drone-like current profile."""
    from progpy.models import BatteryCircuit

    pp = BatteryCircuit(integration_method='rk4')
    params = dict(pp.parameters)
    legs = drone_legs(np.random.default_rng(2013), mean_current_a=3.5,
                      charge_c=0.97 * params['CMax'])
    per_second = int(round(1.0 / PROGPY_DT_S))
    x = pp.initialize()
    voltage, qb, event, eod = [], [], [], []

    def record(state: object) -> None:
        voltage.append(float(np.squeeze(pp.output(state)['v'])))
        qb.append(float(np.squeeze(state['qb'])))
        event.append(float(np.squeeze(pp.event_state(state)['EOD'])))
        eod.append(bool(np.squeeze(pp.threshold_met(state)['EOD'])))

    record(x)
    for k, current in enumerate(legs.sampled(PROGPY_DT_S)):
        x = pp.next_state(x, pp.InputContainer({'i': current}), PROGPY_DT_S)
        if (k + 1) % per_second == 0:
            record(x)
    return {'params': params, 'legs': legs, 'voltage_v': np.asarray(voltage),
            'qb_c': np.asarray(qb), 'event_state': np.asarray(event), 'eod': np.asarray(eod)}


def test_progpy_defaults_map_onto_a_valid_model(progpy_run: dict) -> None:
    p = progpy_run['params']
    m = nasa_from_progpy(p)
    # ProgPy's nominal voltage is its qMax / Cb(1).
    assert float(m.open_circuit_voltage(1.0)) == pytest.approx(p['V0'], abs=1e-6)
    # The Rcp mapping is exact at every SOC.
    s = np.linspace(0.0, 1.0, 11)
    progpy_rcp = p['Rcp0'] + p['Rcp1'] * np.exp(p['Rcp2'] * (1.0 - s))
    ours_rcp = m.rcp0_ohm + m.rcp1_ohm * np.exp(m.rcp2 * s)
    np.testing.assert_allclose(ours_rcp, progpy_rcp, rtol=1e-13)


@pytest.mark.parametrize('dt_s', [1.0, 0.1])
def test_voltage_matches_progpy_within_1_mv_over_a_full_discharge(progpy_run: dict,
                                                                  dt_s: float) -> None:
    p = progpy_run['params']
    m = nasa_from_progpy(p)
    res = simulate(m, m.initial_state(1.0), dt_s, current_a=progpy_run['legs'].sampled(dt_s))
    stride = int(round(1.0 / dt_s))
    ours_v = m.voltage(res.states[::stride], 0.0)
    ref_v = progpy_run['voltage_v']
    assert ours_v.shape == ref_v.shape
    usable = ref_v >= p['VEOD']          # up to ProgPy's end of discharge (3.0 V)
    assert usable.sum() > 1000 and not usable[-1]   # the run does reach EOD
    err = np.max(np.abs(ours_v - ref_v)[usable])
    assert err < 1e-3, f'max voltage error against ProgPy {err * 1e3:.4f} mV at dt {dt_s} s'
    # Same end of discharge: the first whole second at which v < VEOD.
    ours_eod = int(np.argmax(ours_v < p['VEOD']))
    assert ours_eod == int(np.argmax(progpy_run['eod']))


def test_soc_definitions_agree(progpy_run: dict) -> None:
    p = progpy_run['params']
    m = nasa_from_progpy(p)
    res = simulate(m, m.initial_state(1.0), 1.0, current_a=progpy_run['legs'].sampled(1.0))
    ours = m.soc(res.states)
    # ProgPy's event state is min(SOC, (v - VEOD)/VDropoff): it is its SOC until the knee.
    event = progpy_run['event_state']
    charge_limited = (progpy_run['voltage_v'] - p['VEOD']) / p['VDropoff'] > event + 1e-9
    first_eod = int(np.argmax(progpy_run['eod']))
    assert first_eod > 1000 and charge_limited[:first_eod].all()
    np.testing.assert_allclose(ours[charge_limited], event[charge_limited], rtol=0, atol=1e-6)
    # And the charge in Cb itself agrees, so the same qb gives the same SOC in both.
    np.testing.assert_allclose(res.states[:, 0], progpy_run['qb_c'], rtol=0, atol=1e-3)
