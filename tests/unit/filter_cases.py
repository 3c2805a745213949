"""Battery models and filter tunings shared by the filter and tracker tests."""
from __future__ import annotations

import dataclasses
from pathlib import Path

from bhm_nodes.core.battery import FilterTuning, load_battery
from bhm_nodes.models import BatteryModel, RcModel
from bhm_nodes.models.ocv import PolynomialOcv, TableOcv

CONFIG = Path(__file__).resolve().parents[2] / 'config'
SOC_BP = (0.0, 0.1, 0.3, 0.6, 0.9, 1.0)


def _thevenin_tables() -> RcModel:
    """A 4S Thevenin model whose r0, rp and cp all follow SOC tables."""
    return RcModel.from_parameters(ocv=PolynomialOcv((3.353, 2.478, -9.902, 19.01, -14.44, 2.351, 1.319),
                                           scale=4.0),
                         r0_ohm=(0.060, 0.048, 0.044, 0.043, 0.045, 0.050),
                         r1_ohm=(0.040, 0.030, 0.025, 0.024, 0.026, 0.030),
                         c1_f=(900.0, 1200.0, 1500.0, 1600.0, 1400.0, 1000.0),
                         capacity_ah=2.0, coulombic_efficiency=0.98, soc_breakpoints=SOC_BP)


def _rc2_tables() -> RcModel:
    """A 4S 2RC model with SOC tables and a tabulated OCV (piecewise-constant slope)."""
    ocv = TableOcv(soc=SOC_BP, voltage_v=(3.0, 3.45, 3.62, 3.80, 4.05, 4.18), scale=4.0)
    return RcModel.from_parameters(ocv=ocv, capacity_ah=2.0, soc_breakpoints=SOC_BP,
                    r0_ohm=(0.060, 0.048, 0.044, 0.043, 0.045, 0.050),
                    r1_ohm=(0.040, 0.030, 0.025, 0.024, 0.026, 0.030),
                    c1_f=(15000.0, 20000.0, 26000.0, 27000.0, 25000.0, 22000.0),
                    r2_ohm=(0.060, 0.035, 0.026, 0.025, 0.030, 0.045),
                    c2_f=(400.0, 800.0, 1000.0, 1100.0, 900.0, 600.0), coulombic_efficiency=0.99)


TUNING_2 = FilterTuning(initial_std=(0.05, 0.05), process_noise_density=(1e-7, 1e-3),
                        voltage_noise_std_v=0.03, current_noise_std_a=0.2)
TUNING_3 = FilterTuning(initial_std=(0.05, 0.05, 0.05), process_noise_density=(1e-7, 1e-4, 1e-3),
                        voltage_noise_std_v=0.03, current_noise_std_a=0.3)


def _cases() -> dict[str, tuple[BatteryModel, FilterTuning]]:
    pack = load_battery(CONFIG / 'battery_paper000_6s.yaml')
    uav = load_battery(CONFIG / 'battery_paper001_uav.yaml')
    edge = load_battery(CONFIG / 'battery_paper002_edge540t.yaml')
    return {
        'thevenin_constant': (pack.model, pack.tuning),
        'thevenin_tables': (_thevenin_tables(), TUNING_2),
        # Without the current-sensor term: the process noise is diagonal.
        'thevenin_tables_no_current_noise': (
            _thevenin_tables(), dataclasses.replace(TUNING_2, current_noise_std_a=0.0)),
        'rc2_pack': (uav.model, uav.tuning),
        'rc2_tables': (_rc2_tables(), TUNING_3),
        'nasa_edge540t': (edge.model, edge.tuning),
    }


CASES = _cases()
