"""Joint estimation of SOC and the ohmic resistance: a model augmented with a resistance factor.

A battery's resistance grows as it heats, ages or gets cold, and during a flight it can drift by
tens of percent; a filter with a fixed resistance then reads the extra sag as lost charge.
`ResistanceAugmentedModel` wraps any model whose terminal voltage is `e(x) - r(x) * i` and adds
a state `s` (dimensionless, 1 = the battery file's resistance) so that the voltage becomes
`e(x) - s * r(x) * i`, with `s` a random walk. Any estimator of the common interface (EKF, UKF)
run on the augmented model then estimates SOC and `s` jointly, from the same voltage and current;
the current's variation is what makes `s` observable (a constant current cannot separate a
resistance change from an SOC offset, and the filter's covariance says so).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bhm_nodes.core.battery import FilterTuning
from bhm_nodes.models import kernels
from bhm_nodes.models.base import CompiledModel

FloatArray = NDArray[np.float64]

SCALE_LIMITS = (0.2, 5.0)


@dataclass(frozen=True)
class ResistanceAugmentedModel(CompiledModel):
    """`base` with an extra last state `r0_scale` multiplying its ohmic resistance.

    Compiled as the base model is (`bhm_nodes.models.kernels`, the augmented kind): the base
    step with the factor held (a random walk: its noise is the filter's), the voltage
    `e(x) - s r(x) i`, the factor kept within `SCALE_LIMITS`.
    """

    base: CompiledModel
    _params: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        base_params = getattr(self.base, 'params', None)
        if base_params is None or base_params[0] == kernels.KIND_AUGMENTED:
            msg = f'the base model must be a compiled model, not augmented, got {self.base!r}'
            raise TypeError(msg)
        self._set_params(np.concatenate(
            [[kernels.KIND_AUGMENTED, *SCALE_LIMITS, 0.0], base_params]))

    @property
    def name(self) -> str:
        """The base model's name with the augmentation."""
        return f'{self.base.name}+r0'

    @property
    def state_names(self) -> tuple[str, ...]:
        """The base states, then `r0_scale`."""
        return (*self.base.state_names, 'r0_scale')

    @property
    def capacity_ah(self) -> float:
        """The base model's capacity."""
        return self.base.capacity_ah   # type: ignore[attr-defined,no-any-return]

    def initial_state(self, soc: ArrayLike) -> FloatArray:
        """The base rested state with the resistance factor at 1."""
        xb = self.base.initial_state(soc)   # type: ignore[attr-defined]
        return np.concatenate([xb, np.ones(xb.shape[:-1] + (1,))], axis=-1)


def augmented_tuning(tuning: FilterTuning, *, scale_std: float = 0.2,
                     scale_noise_density: float = 1e-5) -> FilterTuning:
    """The base tuning with the factor's initial std and random-walk density (per second)."""
    if not (scale_std > 0 and scale_noise_density >= 0):
        msg = (f'need scale_std > 0 and scale_noise_density >= 0, got {scale_std} and '
               f'{scale_noise_density}')
        raise ValueError(msg)
    return FilterTuning(
        initial_std=(*tuning.initial_std, scale_std),
        process_noise_density=(*tuning.process_noise_density, scale_noise_density),
        voltage_noise_std_v=tuning.voltage_noise_std_v,
        current_noise_std_a=tuning.current_noise_std_a)
