"""Battery models: one compiled implementation of each model's dynamics, output and Jacobians.

- `rc`: the RC-circuit model with N branches (Thevenin 1RC, dual-polarization 2RC);
- `nasa`: NASA's Edge-540T 3-capacitor circuit;
- `schema`: how a model is read from and written to a battery file (each model declares its
  keys and cell-to-pack scaling); `MODEL_SCHEMAS` lists them by `model.type`;
- `ocv`: open-circuit voltage curves; `tables`: interpolation;
- `kernels`: the compiled functions every filter, simulator and tracker calls;
- `eod`: the one simulation loop to the cut-off (`simulate` runs a load profile).

See docs/design.md for how to add a model and docs/equations.md for the equations.
"""
from bhm_nodes.models.base import (BatteryModel, CompiledModel, current_for_power,
                                   SECONDS_PER_HOUR, simulate, SimulationResult)
from bhm_nodes.models.nasa import NASA_SCHEMA, NasaCircuitModel
from bhm_nodes.models.rc import RC_SCHEMAS, RcModel
from bhm_nodes.models.schema import ModelSchema

# Every model a battery file can name, by its `model.type`.
MODEL_SCHEMAS: dict[str, ModelSchema] = {s.type: s for s in (*RC_SCHEMAS, NASA_SCHEMA)}

__all__ = ['BatteryModel', 'CompiledModel', 'current_for_power', 'MODEL_SCHEMAS',
           'ModelSchema', 'NasaCircuitModel', 'RcModel', 'SECONDS_PER_HOUR', 'simulate',
           'SimulationResult']
