"""Battery models: one compiled implementation of each model's dynamics, output and Jacobians.

- `rc`: the RC-circuit model (Thevenin 1RC, dual-polarization 2RC);
- `nasa`: NASA's Edge-540T 3-capacitor circuit;
- `ocv`: open-circuit voltage curves; `tables`: interpolation;
- `kernels`: the compiled functions every filter, simulator and tracker calls;
- `eod`: the one simulation loop to the cut-off (`simulate` runs a load profile).

See docs/design.md for how to add a model and docs/equations.md for the equations.
"""
from bhm_nodes.models.base import (BatteryModel, CompiledModel, current_for_power,
                                   SECONDS_PER_HOUR, simulate, SimulationResult)
from bhm_nodes.models.nasa import NasaCircuitModel
from bhm_nodes.models.rc import Rc2Model, TheveninModel

__all__ = ['BatteryModel', 'CompiledModel', 'current_for_power', 'NasaCircuitModel',
           'Rc2Model', 'SECONDS_PER_HOUR', 'simulate', 'SimulationResult', 'TheveninModel']
