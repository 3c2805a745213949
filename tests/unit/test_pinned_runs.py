"""The compiled models and estimators reproduce the runs of the first, plain numpy implementation.

The values pinned below were recorded with the first implementation: per-call numpy on the
public `BatteryModel` methods, the process noise rebuilt and the states re-validated at every
step. They are an oracle independent of the compiled kernels. The estimators must reproduce those SOC traces, states and
covariances to round-off (1e-12 in SOC), and every model method its former values, on scenarios
that reach the clamped ends of the SOC range, vary the time step, use a separate output current,
and make the UKF repair an indefinite covariance.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
import pytest

from bhm_nodes.core.battery import FilterTuning, load_battery
from bhm_nodes.core.estimators import UnscentedKalmanFilter, guarded_cholesky, make_estimator
from bhm_nodes.models import BatteryModel, NasaCircuitModel, RcModel
from bhm_nodes.models.ocv import PolynomialOcv, TableOcv
from bhm_nodes.config.share import packaged_battery_file, share_file

FloatArray = NDArray[np.float64]

PAPER000_OCV = (3.353, 2.478, -9.902, 19.01, -14.44, 2.351, 1.319)
SOC_BP = (0.0, 0.1, 0.3, 0.6, 0.9, 1.0)
TABLE_OCV = TableOcv(soc=(0.0, 0.1, 0.3, 0.6, 0.9, 1.0),
                     voltage_v=(3.0, 3.45, 3.62, 3.80, 4.05, 4.18), scale=4.0)
EDGE540T = {
    'qmax_c': 2.88e4, 'cmax_c': 2.85e4, 'ccb0_f': 19.4, 'ccb1_f': 1576.0, 'ccb2_f': 41.7,
    'ccb3_f': -203.0, 'rs_ohm': 2.77e-2, 'cs_f': 89.3, 'rcp0_ohm': 1.60e-3, 'rcp1_ohm': 8.45,
    'rcp2': -61.9, 'ccp0_f': 2689.0, 'ccp1_f': -2285.0, 'ccp2': -0.73, 'rp_ohm': 1.0e4,
}
CHECKPOINTS = 8     # SOC samples pinned per trace, evenly spread
UAV_TUNING_AT_PINNING = FilterTuning(initial_std=(0.05, 0.05, 0.05),
                                     process_noise_density=(2.0e-8, 1.0e-4, 1.0e-4),
                                     voltage_noise_std_v=0.05, current_noise_std_a=0.5)


@dataclass(frozen=True)
class Scenario:
    """One estimator run: a model, its tuning, and the inputs of every step."""

    model: BatteryModel
    tuning: FilterTuning
    x0: FloatArray
    p0: FloatArray | None
    dt_s: FloatArray
    current_a: FloatArray
    voltage_v: FloatArray
    output_current_a: FloatArray | None


def _truth_voltages(model: BatteryModel, soc0: float, dt: FloatArray, current: FloatArray,
                    rng: np.random.Generator, noise_v: float) -> FloatArray:
    x = model.initial_state(soc0)
    volts = np.empty(len(current))
    for k, (d, i) in enumerate(zip(dt, current)):
        x = model.clamp(model.step(x, i, d))
        volts[k] = float(model.voltage(x, i)) + rng.normal(0.0, noise_v)
    return volts


def _scenario(model: BatteryModel, tuning: FilterTuning, *, seed: int, n: int,
              dt: FloatArray | float, levels_a: tuple[float, float], soc_truth: float,
              soc_filter: float, output_noise_a: float = 0.0, noise_v: float = 0.02,
              p0: FloatArray | None = None) -> Scenario:
    rng = np.random.default_rng(seed)
    current = np.repeat(rng.uniform(*levels_a, n // 20 + 1), 20)[:n]
    dts = np.broadcast_to(np.asarray(dt, dtype=float), (n,)).copy()
    volts = _truth_voltages(model, soc_truth, dts, current, rng, noise_v)
    i_out = current + rng.normal(0.0, output_noise_a, n) if output_noise_a > 0 else None
    return Scenario(model, tuning, model.initial_state(soc_filter), p0, dts, current, volts,
                    i_out)


def _thevenin_tables() -> RcModel:
    return RcModel.from_parameters(ocv=PolynomialOcv(PAPER000_OCV, scale=4.0),
                         r0_ohm=(0.060, 0.048, 0.044, 0.043, 0.045, 0.050),
                         r1_ohm=(0.040, 0.030, 0.025, 0.024, 0.026, 0.030),
                         c1_f=(900.0, 1200.0, 1500.0, 1600.0, 1400.0, 1000.0),
                         capacity_ah=2.0, coulombic_efficiency=0.98, soc_breakpoints=SOC_BP)


def _rc2_tables() -> RcModel:
    return RcModel.from_parameters(ocv=TABLE_OCV, capacity_ah=2.0, soc_breakpoints=SOC_BP,
                    r0_ohm=(0.060, 0.048, 0.044, 0.043, 0.045, 0.050),
                    r1_ohm=(0.040, 0.030, 0.025, 0.024, 0.026, 0.030),
                    c1_f=(15000.0, 20000.0, 26000.0, 27000.0, 25000.0, 22000.0),
                    r2_ohm=(0.060, 0.035, 0.026, 0.025, 0.030, 0.045),
                    c2_f=(400.0, 800.0, 1000.0, 1100.0, 900.0, 600.0),
                    coulombic_efficiency=0.99)


def scenarios() -> dict[str, Scenario]:
    """The pinned runs (deterministic: seeded generators, fixed models)."""
    pack = load_battery(packaged_battery_file())
    uav = load_battery(share_file('config', 'battery_paper001_uav.yaml'))
    edge = load_battery(share_file('config', 'battery_paper002_edge540t.yaml'))
    tuning2 = FilterTuning(initial_std=(0.05, 0.05), process_noise_density=(1e-7, 1e-3),
                           voltage_noise_std_v=0.03, current_noise_std_a=0.2)
    tuning3 = FilterTuning(initial_std=(0.05, 0.05, 0.05),
                           process_noise_density=(1e-7, 1e-4, 1e-3), voltage_noise_std_v=0.03)
    irregular = np.tile([0.1, 0.1, 0.25, 1.0, 0.5], 120)
    return {
        # The default pack: 10 Hz, a filter started 10 % off.
        'thevenin_pack': _scenario(pack.model, pack.tuning, seed=1, n=1200, dt=0.1,
                                   levels_a=(5.0, 35.0), soc_truth=0.9, soc_filter=0.8),
        # SOC tables, irregular steps, an output current of its own, down to the empty end.
        'thevenin_tables_empty': _scenario(_thevenin_tables(), tuning2, seed=2, n=600,
                                           dt=irregular, levels_a=(10.0, 30.0), soc_truth=0.2,
                                           soc_filter=0.12, output_noise_a=0.5),
        # Charging past full: the clamp at SOC 1.
        'thevenin_tables_full': _scenario(_thevenin_tables(), tuning2, seed=3, n=300, dt=1.0,
                                          levels_a=(-6.0, -2.0), soc_truth=0.97,
                                          soc_filter=0.99),
        # The file's model with the tuning it had when the pins were recorded (the pins are
        # about the code's arithmetic, not about the file's tuning, which may be revised).
        'rc2_pack': _scenario(uav.model, UAV_TUNING_AT_PINNING, seed=4, n=600, dt=1.0,
                              levels_a=(40.0, 120.0), soc_truth=0.95, soc_filter=1.0),
        'rc2_tables': _scenario(_rc2_tables(), tuning3, seed=5, n=600, dt=irregular,
                                levels_a=(2.0, 12.0), soc_truth=0.6, soc_filter=0.5,
                                output_noise_a=0.3),
        'nasa_edge540t': _scenario(edge.model, edge.tuning, seed=6, n=800, dt=1.0,
                                   levels_a=(10.0, 40.0), soc_truth=0.95, soc_filter=0.9),
        # Near empty, where the SOC functions are clipped, with irregular steps.
        'nasa_low_soc': _scenario(NasaCircuitModel(**EDGE540T), edge.tuning, seed=7, n=300,
                                  dt=irregular[:300], levels_a=(10.0, 30.0), soc_truth=0.06,
                                  soc_filter=0.04, output_noise_a=0.4),
        # An indefinite starting covariance, which the UKF repairs (pinned for the UKF only).
        'thevenin_indefinite_p0': _scenario(pack.model, pack.tuning, seed=8, n=100, dt=0.1,
                                            levels_a=(5.0, 35.0), soc_truth=0.7, soc_filter=0.6,
                                            p0=np.array([[1e-2, 2e-2], [2e-2, 1e-2]])),
    }


def run(scenario: Scenario, name: str) -> dict[str, Any]:
    """Run one estimator over a scenario and return the figures that are pinned."""
    est = make_estimator(name, scenario.model, scenario.tuning)
    est.reset(scenario.x0, scenario.p0)
    n = len(scenario.current_a)
    socs = np.empty(n)
    last = None
    for k in range(n):
        i_out = None if scenario.output_current_a is None else scenario.output_current_a[k]
        last = est.step(float(scenario.dt_s[k]), float(scenario.current_a[k]),
                        float(scenario.voltage_v[k]), i_out)
        socs[k] = est.soc
    picks = np.linspace(0, n - 1, CHECKPOINTS).round().astype(int)
    out: dict[str, Any] = {
        'soc': socs[picks].tolist(), 'x': est.x.tolist(), 'p': est.p.tolist(),
        'soc_std': est.soc_std, 'voltage_pred_v': last.voltage_pred_v,
        'innovation_v': last.innovation_v, 'innovation_std_v': last.innovation_std_v,
    }
    if isinstance(est, UnscentedKalmanFilter):
        out['repairs'] = est.repairs
    return out


def model_probe(model: BatteryModel) -> dict[str, Any]:
    """The `BatteryModel` methods on states inside and outside SOC [0, 1], per-state inputs."""
    rng = np.random.default_rng(9)
    x = model.initial_state(np.array([-0.03, 0.05, 0.37, 0.81, 1.02]))
    x[:, 1:] += rng.normal(0.0, 30.0 if isinstance(model, NasaCircuitModel) else 0.05,
                           (5, model.n_states - 1))
    current = rng.uniform(-10.0, 40.0, 5)
    dt = rng.uniform(0.05, 2.0, 5)
    e, r = model.source_and_resistance(x)
    return {
        'step': model.step(x, current, dt).tolist(),
        'voltage': model.voltage(x, current).tolist(),
        'e': e.tolist(), 'r': r.tolist(),
        'state_jacobian': model.state_jacobian(x, current, dt).tolist(),
        'output_jacobian': model.output_jacobian(x, current).tolist(),
    }


def models() -> dict[str, BatteryModel]:
    """The models whose methods are pinned."""
    return {
        'thevenin_pack': load_battery(packaged_battery_file()).model,
        'thevenin_tables': _thevenin_tables(),
        'rc2_pack': load_battery(share_file('config', 'battery_paper001_uav.yaml')).model,
        'rc2_tables': _rc2_tables(),
        'nasa': NasaCircuitModel(**EDGE540T),
    }


SCENARIO_NAMES = ('thevenin_pack', 'thevenin_tables_empty', 'thevenin_tables_full', 'rc2_pack',
                  'rc2_tables', 'nasa_edge540t', 'nasa_low_soc', 'thevenin_indefinite_p0')
# The estimators that existed before the speed work, hence pinned (the joint estimators came
# later: they have their own tests).
PINNED_ESTIMATORS = ('cc', 'ekf', 'ukf')
RUNS = [(key, name) for key in SCENARIO_NAMES
        for name in (('ukf',) if key == 'thevenin_indefinite_p0' else PINNED_ESTIMATORS)]


@pytest.fixture(scope='module')
def built_scenarios() -> dict[str, Scenario]:
    return scenarios()


def test_the_pins_cover_every_run() -> None:
    assert sorted(PINNED_RUNS) == sorted(f'{key}/{name}' for key, name in RUNS)
    assert sorted(PINNED_PROBES) == sorted(models())


@pytest.mark.parametrize(('key', 'name'), RUNS)
def test_estimators_reproduce_the_pinned_runs(built_scenarios: dict[str, Scenario], key: str,
                                              name: str) -> None:
    got = run(built_scenarios[key], name)
    want = PINNED_RUNS[f'{key}/{name}']
    np.testing.assert_allclose(got['soc'], want['soc'], rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(got['x'], want['x'], rtol=1e-12, atol=1e-12)
    p_want = np.asarray(want['p'])
    np.testing.assert_allclose(got['p'], p_want, rtol=1e-9, atol=1e-12 * np.abs(p_want).max())
    for label in ('soc_std', 'voltage_pred_v', 'innovation_v', 'innovation_std_v'):
        assert got[label] == pytest.approx(want[label], rel=1e-12, abs=1e-12), label
    assert got.get('repairs') == want.get('repairs')


@pytest.mark.parametrize('key', sorted(models()))
def test_model_methods_reproduce_the_pinned_values(key: str) -> None:
    got = model_probe(models()[key])
    for label, want in PINNED_PROBES[key].items():
        np.testing.assert_allclose(got[label], want, rtol=1e-12, atol=1e-15, err_msg=label)


def _probe_states(model: BatteryModel, n: int, seed: int) -> tuple[FloatArray, FloatArray,
                                                                   FloatArray]:
    rng = np.random.default_rng(seed)
    socs = np.concatenate([[-0.02, 0.0, 1.0, 1.01], rng.uniform(0.0, 1.0, n - 4)])
    x = model.initial_state(socs)
    x[:, 1:] += rng.normal(0.0, 30.0 if isinstance(model, NasaCircuitModel) else 0.05,
                           (n, model.n_states - 1))
    return x, rng.uniform(-10.0, 40.0, n), rng.uniform(0.05, 2.0, n)


@pytest.mark.parametrize('key', sorted(models()))
def test_single_state_methods_equal_the_array_methods(key: str) -> None:
    """`predict_one`, `measure_one`, `voltage_one`: the same numbers, bit for bit."""
    model = models()[key]
    x, current, dt = _probe_states(model, 12, 1)
    for row, i, d in zip(x, current.tolist(), dt.tolist()):
        x_next, jac = model.predict_one(row, i, d)
        np.testing.assert_array_equal(x_next, model.step(row, i, d))
        np.testing.assert_array_equal(jac, model.state_jacobian(row, i, d))
        v, h = model.measure_one(row, i)
        assert v == float(model.voltage(row, i)) == model.voltage_one(row, i)
        np.testing.assert_array_equal(h, model.output_jacobian(row, i))


@pytest.mark.parametrize('key', sorted(models()))
def test_a_few_states_on_floats_equal_the_array_version(key: str) -> None:
    """Up to 9 states under one current and step go state by state; the numbers do not change."""
    model = models()[key]
    x, _, _ = _probe_states(model, 20, 2)
    for i, dt in ((12.5, 1.0), (-3.0, 0.1), (0.0, 7.0)):
        full_step, full_v = model.step(x, i, dt), model.voltage(x, i)   # the array version
        for k in (1, 5, 9):
            np.testing.assert_array_equal(model.step(x[:k], i, dt), full_step[:k])
            np.testing.assert_array_equal(model.voltage(x[:k], i), full_v[:k])
        np.testing.assert_array_equal(model.step(x[3], i, dt), full_step[3])
        assert model.voltage(x[3], i) == full_v[3]
        assert np.shape(model.voltage(x[3], i)) == ()
        # Column-major input (a UKF's sigma points), a repeated step (the cached decay).
        np.testing.assert_array_equal(model.step(np.asfortranarray(x[:7]), i, dt),
                                      full_step[:7])


def test_guarded_cholesky_is_numpys_factor() -> None:
    rng = np.random.default_rng(4)
    for n in (1, 2, 3, 4, 6):
        for _ in range(50):
            scale = 10.0 ** rng.uniform(-3, 3)   # a covariance's units, not its conditioning
            a = rng.normal(size=(n, n)) * scale
            p = a @ a.T + 0.1 * scale ** 2 * np.eye(n)
            root, repaired = guarded_cholesky(p)
            ref = np.linalg.cholesky(p)
            assert not repaired
            np.testing.assert_allclose(root, ref, rtol=1e-13, atol=1e-14 * np.abs(ref).max())
    # Not positive definite: repaired; a stack of matrices: numpy's own routine.
    root, repaired = guarded_cholesky(np.array([[1.0, 2.0], [2.0, 1.0]]))
    assert repaired and np.all(np.isfinite(root))
    stack = np.stack([np.eye(2), 4.0 * np.eye(2)])
    np.testing.assert_array_equal(guarded_cholesky(stack)[0], np.linalg.cholesky(stack))


PINNED_RUNS: dict[str, dict[str, Any]] = {
    'thevenin_pack/cc': {
        'soc': [
            0.799905765515088, 0.7825271012277961, 0.7684662574034198, 0.7512017845579498,
            0.735171503932968, 0.7188958692371487, 0.7011161533673856, 0.6839224934571868,
        ],
        'x': [0.6839224934571868, 1.0073069784620456],
        'p': [[0.0025024023148147844, 0.0], [0.0, 0.09040460315811116]],
        'soc_std': 0.05002401737980252,
        'voltage_pred_v': 20.59556635631114,
        'innovation_v': 0.5847319368454507,
        'innovation_std_v': 0.0,
    },
    'thevenin_pack/ekf': {
        'soc': [
            0.9001210753077742, 0.8795489248521792, 0.8655266174687696, 0.8482891971247022,
            0.8322532951560335, 0.8159668680194524, 0.7982208319048774, 0.7811217715828079,
        ],
        'x': [0.7811217715828079, 0.965431406911683],
        'p': [
            [8.611076891985068e-05, 0.0004908014635509174],
            [0.0004908014635509174, 0.003689623819561786],
        ],
        'soc_std': 0.009279588833555648,
        'voltage_pred_v': 21.17544717844688,
        'innovation_v': 0.007543534714123723,
        'innovation_std_v': 0.06235003101807137,
    },
    'thevenin_pack/ukf': {
        'soc': [
            0.8982564777710159, 0.8791005064989892, 0.8650815876883113, 0.8478474213195375,
            0.831814653769425, 0.8155312854040809, 0.7977882832770469, 0.780692217089152,
        ],
        'x': [0.780692217089152, 0.9631651909943858],
        'p': [
            [8.621741316393501e-05, 0.0004913247628679741],
            [0.0004913247628679741, 0.003692146294334614],
        ],
        'soc_std': 0.009285333228481086,
        'voltage_pred_v': 21.17525340132609,
        'innovation_v': 0.007561166794193497,
        'innovation_std_v': 0.062351004517557734,
        'repairs': 0,
    },
    'thevenin_tables_empty/cc': {
        'soc': [0.11979267225234323, 0.039961421429298996, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        'x': [0.0, 0.7434130055079622],
        'p': [
            [0.0025235233796296556, -0.0045212320849367955],
            [-0.0045212320849367955, 0.02645395348662308],
        ],
        'soc_std': 0.05023468303502726,
        'voltage_pred_v': 11.917183013476814,
        'innovation_v': 0.017932728466860226,
        'innovation_std_v': 0.0,
    },
    'thevenin_tables_empty/ekf': {
        'soc': [
            0.16524009725426375, 0.09062678329222978, 0.028459346862617804, 0.0, 0.0, 0.0, 0.0,
            0.0,
        ],
        'x': [0.0, 0.7374839251048435],
        'p': [
            [1.9544733632492217e-05, -2.556086945296189e-07],
            [-2.556086945296189e-07, 0.0004782775528713209],
        ],
        'soc_std': 0.004420942618095401,
        'voltage_pred_v': 11.923112093879933,
        'innovation_v': 0.02561704583410851,
        'innovation_std_v': 0.043825729157844294,
    },
    'thevenin_tables_empty/ukf': {
        'soc': [
            0.16208900290804582, 0.12135534791688583, 0.05370149431550863, 0.0, 0.0, 0.0, 0.0,
            0.0,
        ],
        'x': [0.0, 0.7435545417054477],
        'p': [
            [4.599661604445048e-06, 1.6945778554862836e-05],
            [1.6945778554862836e-05, 0.0005774805481450789],
        ],
        'soc_std': 0.0021446821686312983,
        'voltage_pred_v': 11.917041477279328,
        'innovation_v': 0.02355066534822292,
        'innovation_std_v': 0.04543380610530143,
        'repairs': 0,
    },
    'thevenin_tables_full/cc': {
        'soc': [0.990770035453444, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
        'x': [1.0, -0.10566398780664353],
        'p': [
            [0.0025302314814814614, -0.00026536032386290554],
            [-0.00026536032386290554, 0.015533409271204807],
        ],
        'soc_std': 0.05030140635689485,
        'voltage_pred_v': 16.934096430348223,
        'innovation_v': 0.017620485916125972,
        'innovation_std_v': 0.0,
    },
    'thevenin_tables_full/ekf': {
        'soc': [0.9737553219805667, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
        'x': [1.0, -0.1140248538863214],
        'p': [
            [5.8254587930170194e-05, -1.196439286125415e-07],
            [-1.196439286125415e-07, 0.000566685894256258],
        ],
        'soc_std': 0.007632469320617685,
        'voltage_pred_v': 16.9424572964279,
        'innovation_v': 0.025002415766977037,
        'innovation_std_v': 0.04929645197388885,
    },
    'thevenin_tables_full/ukf': {
        'soc': [0.9861738479432935, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
        'x': [1.0, -0.13204807043905012],
        'p': [
            [0.00012194118849008852, 0.0003635952271975835],
            [0.0003635952271975835, 0.0022595044227299004],
        ],
        'soc_std': 0.0110426984243023,
        'voltage_pred_v': 16.96048051298063,
        'innovation_v': 0.026906313378759705,
        'innovation_std_v': 0.06910300508264126,
        'repairs': 0,
    },
    'rc2_pack/cc': {
        'soc': [
            0.9990410312961374, 0.9348878531474176, 0.8764657629983383, 0.8125448331212737,
            0.7405198202905743, 0.675988413679996, 0.6190240771768967, 0.5614668872214836,
        ],
        'x': [0.5614668872214836, 1.1428339989626894, 1.6876046075014095],
        'p': [
            [0.0025120103503187084, 0.0, 0.0],
            [0.0, 0.02831560487039533, 0.0],
            [0.0, 0.0, 0.01342029778564621],
        ],
        'soc_std': 0.05011995960013045,
        'voltage_pred_v': 18.553208723796544,
        'innovation_v': -0.32852215739001167,
        'innovation_std_v': 0.0,
    },
    'rc2_pack/ekf': {
        'soc': [
            0.974434067828041, 0.914915388986643, 0.8564331569564483, 0.7926124670520365,
            0.72048497107239, 0.6558023169894432, 0.5982247414154763, 0.5407423110679174,
        ],
        'x': [0.5407423110679174, 1.2694255384283795, 1.734314538481278],
        'p': [
            [2.0123790646656466e-05, 8.380417152162106e-05, 3.425478959232531e-05],
            [8.380417152162106e-05, 0.009535421656920971, -0.00867682573518018],
            [3.425478959232531e-05, -0.00867682573518018, 0.009122103978031567],
        ],
        'soc_std': 0.004485954819952656,
        'voltage_pred_v': 18.25252075715764,
        'innovation_v': -0.036843578337204974,
        'innovation_std_v': 0.057525659510250494,
    },
    'rc2_pack/ukf': {
        'soc': [
            0.9534247170428225, 0.8860692030539112, 0.8284035205125176, 0.7634027178412719,
            0.691243357691035, 0.6264992437461255, 0.5701666369566497, 0.5125566177842196,
        ],
        'x': [0.5125566177842196, 1.148891749931986, 1.6903313984033164],
        'p': [
            [0.00018020290602989458, 0.0007538855388353015, 0.0002748407725757488],
            [0.0007538855388353015, 0.012341170701230463, -0.007669768129559913],
            [0.0002748407725757488, -0.007669768129559913, 0.009483501921181556],
        ],
        'soc_std': 0.013423967596425975,
        'voltage_pred_v': 18.25012201010594,
        'innovation_v': -0.03572739691974647,
        'innovation_std_v': 0.057619324617042014,
        'repairs': 0,
    },
    'rc2_tables/cc': {
        'soc': [
            0.499861812097985, 0.46477840959036876, 0.44599023102285895, 0.41256149852962154,
            0.368904454037303, 0.33939318315422906, 0.3048268817857304, 0.27104745403937347,
        ],
        'x': [0.27104745403937347, 0.05351353514873737, 0.18569512236233202],
        'p': [
            [0.0025233999999999656, -3.724941538033504e-05, -0.0005596768017020526],
            [-3.724941538033504e-05, 0.017908935584554204, 8.265890184088729e-06],
            [-0.0005596768017020526, 8.265890184088729e-06, 0.013644886014272764],
        ],
        'soc_std': 0.050233454987686894,
        'voltage_pred_v': 14.047267529751204,
        'innovation_v': 0.29023450422945984,
        'innovation_std_v': 0.0,
    },
    'rc2_tables/ekf': {
        'soc': [
            0.5657213334323857, 0.5387347032321088, 0.5211432359432018, 0.488341355428301,
            0.4456269380834393, 0.4168219121400875, 0.381937057904494, 0.3496157575954645,
        ],
        'x': [0.3496157575954645, 0.004948130732750234, 0.16760324696636206],
        'p': [
            [0.0006030255624141734, 0.0012491535601706356, 0.00019806479911912303],
            [0.0012491535601706356, 0.008264014888248641, -0.005129262414623472],
            [0.00019806479911912303, -0.005129262414623472, 0.00596087998154523],
        ],
        'soc_std': 0.024556578801090623,
        'voltage_pred_v': 14.333029134989436,
        'innovation_v': 0.00989531380765385,
        'innovation_std_v': 0.04462122562372666,
    },
    'rc2_tables/ukf': {
        'soc': [
            0.5657213984621091, 0.5383680686710212, 0.5207322580619183, 0.4879059836758813,
            0.44515308262527276, 0.4163227166870482, 0.3814559706979851, 0.34907479209237163,
        ],
        'x': [0.34907479209237163, 0.003830307619110158, 0.16742329465612618],
        'p': [
            [0.0005769454338881457, 0.0011962228706509615, 0.00018841739712597606],
            [0.0011962228706509615, 0.00815622997770319, -0.005148478059882277],
            [0.00018841739712597606, -0.005148478059882277, 0.0059569426241480915],
        ],
        'soc_std': 0.02401968846359473,
        'voltage_pred_v': 14.333024747020408,
        'innovation_v': 0.009904977893675948,
        'innovation_std_v': 0.04462112800502677,
        'repairs': 0,
    },
    'nasa_edge540t/cc': {
        'soc': [
            0.8990825652238219, 0.7946518777519573, 0.7041249180708469, 0.5978718117585404,
            0.5074898139389831, 0.40701781130451875, 0.307162857273353, 0.19641366994074305,
        ],
        'x': [5897.789593311177, 24.33362671628811, 51.60524324738296],
        'p': [
            [2043589.508354734, 786.742532963066, 0.021089489494275058],
            [786.742532963066, 305.19359702426823, -1.3785831273830753e-05],
            [0.021089489494275058, -1.3785831273830753e-05, 1.4427648296574644],
        ],
        'soc_std': 0.05015935834041818,
        'voltage_pred_v': 17.313209519572535,
        'innovation_v': 0.07115375671213897,
        'innovation_std_v': 0.0,
    },
    'nasa_edge540t/ekf': {
        'soc': [
            0.9463776194006609, 0.8444251043939761, 0.7543219310129546, 0.6476399695451476,
            0.5573869482503426, 0.4565997394219061, 0.3568553249672757, 0.24609986672067607,
        ],
        'x': [7313.846201539268, 26.626558474410484, 51.743318399672894],
        'p': [
            [5040.861903208283, 44.15938632388736, 2.2414291414775116],
            [44.15938632388736, 256.6341598018926, -2.4851434951026334],
            [2.2414291414775116, -2.4851434951026334, 1.3218987586263127],
        ],
        'soc_std': 0.0024911939466919913,
        'voltage_pred_v': 17.367460174564542,
        'innovation_v': 0.021325622976853253,
        'innovation_std_v': 0.0561617394287444,
    },
    'nasa_edge540t/ukf': {
        'soc': [
            0.9441114773014008, 0.8444165618787949, 0.7543171455053973, 0.6476362266218249,
            0.5573833347073844, 0.45659583657580016, 0.35685093839706983, 0.24609530674012803,
        ],
        'x': [7313.716242093648, 26.62742743706444, 51.74328458254168],
        'p': [
            [5040.772294232249, 44.159235631999934, 2.2416962281982165],
            [44.159235631999934, 256.6328616731741, -2.485142242418287],
            [2.2416962281982165, -2.485142242418287, 1.3218992874845532],
        ],
        'soc_std': 0.002491171804215661,
        'voltage_pred_v': 17.367454047984854,
        'innovation_v': 0.021328240748612615,
        'innovation_std_v': 0.05616181131577852,
        'repairs': 0,
    },
    'nasa_low_soc/cc': {
        'soc': [
            0.03992103980730055, 0.024894631197541983, 0.01408846646277262, 0.0021349633347288455,
            0.0, 0.0, 0.0, 0.0,
        ],
        'x': [300.0, 2297.043791170748, 49.556792688739314],
        'p': [
            [2032267.5216523577, -91563.22748417797, 4.2141893311751],
            [-91563.22748417797, 37638.76636175107, -0.2099778418438495],
            [4.2141893311751, -0.2099778418438495, 1.2993427501029928],
        ],
        'soc_std': 0.05002021778563222,
        'voltage_pred_v': 9.22321828088173,
        'innovation_v': 0.13645295800532864,
        'innovation_std_v': 0.0,
    },
    'nasa_low_soc/ekf': {
        'soc': [
            0.05087066573952348, 0.039726287339842736, 0.031271881179367744, 0.021996718654960334,
            0.010367052414088973, 0.0, 0.0, 0.0,
        ],
        'x': [300.0, 2089.0841458572454, 49.439910304968265],
        'p': [
            [22.623551898872062, 452.74438207044943, 0.26802637022461795],
            [452.74438207044943, 9441.75578447602, -0.20065960213138528],
            [0.26802637022461795, -0.20065960213138528, 1.298382012268421],
        ],
        'soc_std': 0.00016689200611099195,
        'voltage_pred_v': 9.739278751470891,
        'innovation_v': 0.14276680343177617,
        'innovation_std_v': 0.1650526512239861,
    },
    'nasa_low_soc/ukf': {
        'soc': [
            0.05245812894260249, 0.046081117668065885, 0.03398559122599554, 0.022797984633137425,
            0.010229254178829805, 0.0001379425442956661, 0.0, 0.0,
        ],
        'x': [300.0, 2192.8280299959815, 49.34536423574361],
        'p': [
            [7.168138007084335, 130.96308803628781, 0.23833680791878648],
            [130.96308803628781, 2742.288890945315, -0.8189792352075151],
            [0.23833680791878648, -0.8189792352075151, 1.2980835803592334],
        ],
        'soc_std': 9.394167923596167e-05,
        'voltage_pred_v': 9.48354570562414,
        'innovation_v': 0.4056084125185766,
        'innovation_std_v': 0.16506145949552606,
        'repairs': 0,
    },
    'thevenin_indefinite_p0/ukf': {
        'soc': [
            0.7103484911850771, 0.7238402525651009, 0.7220236138103243, 0.7200458714963898,
            0.7190318150181271, 0.7173253425260665, 0.7153119044394318, 0.7133089189546457,
        ],
        'x': [0.7133089189546457, 0.4282077452841929],
        'p': [
            [8.985710774125532e-05, 0.0004884077829234922],
            [0.0004884077829234922, 0.0035469283082561645],
        ],
        'soc_std': 0.00947929890557605,
        'voltage_pred_v': 20.493902435760184,
        'innovation_v': 0.0020295660475859734,
        'innovation_std_v': 0.062350877062046034,
        'repairs': 1,
    },
}

PINNED_PROBES: dict[str, dict[str, Any]] = {
    'thevenin_pack': {
        'step': [
            [-0.03164875484166601, 0.007743265980743964],
            [0.049729344565109364, 0.019851909161956977],
            [0.3698986307361362, -0.07976319510851321],
            [0.8106702511721929, 0.01247601484846805],
            [1.0189195114411644, 0.08439900653462164],
        ],
        'voltage': [
            17.64358072327501, 18.393164359549463, 19.315699039390744, 24.231692482829807,
            24.122900628410182,
        ],
        'e': [
            20.158141846799147, 20.714448036427303, 21.840304305497142, 23.622148369483412,
            24.956827348865406,
        ],
        'r': [0.0703, 0.0703, 0.0703, 0.0703, 0.0703],
        'state_jacobian': [
            [[1.0, 0.0], [0.0, 0.9728023011153227]],
            [[1.0, 0.0], [0.0, 0.9951085634714314]],
            [[1.0, 0.0], [0.0, 0.9983128316962175]],
            [[1.0, 0.0], [0.0, 0.9548100513790153]],
            [[1.0, 0.0], [0.0, 0.9469694403875155]],
        ],
        'output_jacobian': [
            [0.0, -1.0],
            [9.739385651250004, -1.0],
            [1.8443769187188082, -1.0],
            [5.8661644110084215, -1.0],
            [0.0, -1.0],
        ],
    },
    'thevenin_tables': {
        'step': [
            [-0.034847339234498065, -1.8930627049079662e-05],
            [0.04920427302142152, 0.017638515596659847],
            [0.3697019743642405, -0.08124734349335432],
            [0.811970538446247, 0.02166482034728118],
            [1.0168233636370232, 0.07613322179415109],
        ],
        'voltage': [
            11.306001485327622, 12.022521673039762, 13.016065282547087, 16.122139061178263,
            16.025707348541637,
        ],
        'e': [
            13.452141846799144, 13.80558452583355, 14.587808627448796, 15.73716383169633,
            16.61882734886541,
        ],
        'r': [0.06, 0.054, 0.04376666666666666, 0.044399999999999995, 0.05],
        'state_jacobian': [
            [[1.0, 0.0], [0.0, 0.9727222386143682]],
            [[1.0, 0.0], [-0.015869652921527935, 0.9951938808190649]],
            [[1.0, 0.0], [-0.0003254235738220546, 0.9983852380640028]],
            [[1.0, 0.0], [-0.004659541381443436, 0.9559734609814119]],
            [[1.0, 0.0], [0.0, 0.9365228926034262]],
        ],
        'output_jacobian': [
            [0.0, -1.0],
            [10.455285662597309, -1.0],
            [1.3492908839873314, -1.0],
            [3.9685803625164184, -1.0],
            [0.0, -1.0],
        ],
    },
    'rc2_pack': {
        'step': [
            [-0.03018698870400033, -0.03930189925611599, 0.013911905358859703],
            [0.05003726824647519, -0.0828834226466055, 0.03235709501790537],
            [0.37011507375069713, 0.05659218442770476, -0.02364422005192114],
            [0.8098340985643759, 0.02216544125275124, 0.01415281872033851],
            [1.0195138002089412, -0.01773600272486822, -0.03809651536039526],
        ],
        'voltage': [
            15.163681522013913, 19.394390197536822, 22.99162775145796, 23.961922818098405,
            24.797281025797837,
        ],
        'e': [
            15.712199351445193, 19.13481202747428, 22.61745789901579, 25.175869084268076,
            26.305137846048726,
        ],
        'r': [0.0385, 0.0385, 0.0385, 0.0385, 0.0385],
        'state_jacobian': [
            [[1.0, 0.0, 0.0], [0.0, 0.9976375415114188, 0.0], [0.0, 0.0, 0.9941652783700163]],
            [[1.0, 0.0, 0.0], [0.0, 0.9990043480007956, 0.0], [0.0, 0.0, 0.9975384915172214]],
            [[1.0, 0.0, 0.0], [0.0, 0.9978684414192439, 0.0], [0.0, 0.0, 0.9947346504672797]],
            [[1.0, 0.0, 0.0], [0.0, 0.9990522411109594, 0.0], [0.0, 0.0, 0.9976568128908717]],
            [[1.0, 0.0, 0.0], [0.0, 0.9977652856435887, 0.0], [0.0, 0.0, 0.9944802564171535]],
        ],
        'output_jacobian': [
            [0.0, -1.0, -1.0],
            [23.184000000000065, -1.0, -1.0],
            [4.48, -1.0, -1.0],
            [5.963999999999973, -1.0, -1.0],
            [0.0, -1.0, -1.0],
        ],
    },
    'rc2_tables': {
        'step': [
            [-0.03309518661957668, -0.03853755734187289, 0.065832564652729],
            [0.050616893830254486, -0.08298357885474308, 0.024657286594561047],
            [0.37190479278053973, 0.05651986656573152, -0.03461744048814546],
            [0.8072538667164004, 0.022283102184556036, 0.0328245753033625],
            [1.0119520320985635, -0.01701553065430493, 0.05410213685149091],
        ],
        'voltage': [
            11.173166370513329, 13.314095694574988, 15.038812891445719, 14.465949494191882,
            14.824582235333287,
        ],
        'e': [
            12.027999351445192, 12.950012027474278, 14.61345789901579, 15.865929084268073,
            16.782837846048725,
        ],
        'r': [0.06, 0.054, 0.04376666666666666, 0.044399999999999995, 0.05],
        'state_jacobian': [
            [[1.0, 0.0, 0.0], [0.0, 0.9973701487789729, 0.0], [0.0, 0.0, 0.9362873199381639]],
            [
                [1.0, 0.0, 0.0],
                [0.0007320921426855385, 0.9989141788199446, 0.0],
                [0.050202130285417576, 0.0, 0.9769221537639963],
            ],
            [
                [1.0, 0.0, 0.0],
                [6.608816178347013e-05, 0.9978085093246621, 0.0],
                [0.0039955364674235435, 0.0, 0.9473769635043673],
            ],
            [
                [1.0, 0.0, 0.0],
                [0.00020310926363234537, 0.9990263676614661, 0.0],
                [0.014224179926797247, 0.0, 0.9771152235299607],
            ],
            [[1.0, 0.0, 0.0], [0.0, 0.9977382290284963, 0.0], [0.0, 0.0, 0.946153601753149]],
        ],
        'output_jacobian': [
            [0.0, -1.0, -1.0],
            [17.190925184220653, -1.0, -1.0],
            [2.367604341779895, -1.0, -1.0],
            [3.123126187676247, -1.0, -1.0],
            [0.0, -1.0, -1.0],
        ],
    },
    'nasa': {
        'step': [
            [-577.5059245992373, -1.5732473522612196, 20.47881953567233],
            [1729.4853404824128, -53.990051913923416, 11.107901091310929],
            [10858.850436644028, 4.396555938211131, -18.158620339114186],
            [23365.02690882055, 27.216153803344433, 23.44822477149658],
            [29311.466219327183, 37.68060679204456, 29.79392582409789],
        ],
        'voltage': [
            -28.630215333779372, 17.433942345319767, 18.25283131286355, 19.146626910402556,
            20.77691580855859,
        ],
        'e': [
            -28.630215333779372, 17.433942345319767, 18.25283131286355, 19.146626910402556,
            20.77691580855859,
        ],
        'r': [0.0, 0.0, 0.0, 0.0, 0.0],
        'state_jacobian': [
            [
                [0.9999918557257077, 3.91086438790031e-07, 1.769304829464418e-06],
                [8.142390256172605e-06, 0.9995369794809279, -1.7688955315761314e-06],
                [6.018800875246857e-06, -2.890216261875966e-07, 0.5279568710584511],
            ],
            [
                [0.9999999819881054, 1.3694762499352656e-07, 7.451587967050758e-07],
                [0.00037932812448919983, 0.9964251328437244, -7.438261308486456e-07],
                [1.5792586370234946e-08, -1.2007383123482667e-07, 0.7641346583703089],
            ],
            [
                [0.9999999924916807, 1.508596376100679e-07, 1.596193419876187e-06],
                [0.00042651818377920157, 0.3896276388154548, -1.0336408874235539e-06],
                [5.706966832603575e-09, -1.1466626703507087e-07, 0.5620045850634925],
            ],
            [
                [0.9999999916384765, 4.448031331761281e-08, 7.092979761887807e-07],
                [0.00011454595496966617, 0.7572474481571746, -6.192213142455467e-07],
                [7.376793539507985e-09, -3.924190239524291e-08, 0.7740916049732008],
            ],
            [
                [0.9999998957911205, 9.411914700825411e-08, 1.6735269222930683e-06],
                [7.87794085692708e-08, 0.5553010960528014, -1.2651461347053894e-06],
                [7.821640934217138e-08, -7.064332484156735e-08, 0.5465313313378795],
            ],
        ],
        'output_jacobian': [
            [0.051546391752577324, -0.0024752475247524753, -0.011198208286674132],
            [0.00027068183128975756, -0.0020580419043886252, -0.011198208286674132],
            [5.2675147378625e-05, -0.0010583665005590354, -0.011198208286674132],
            [0.00013200951442586572, -0.0007022433869944999, -0.011198208286674132],
            [0.0006973014434139878, -0.0006297871865236484, -0.011198208286674132],
        ],
    },
}


