"""Warning levels from SOC and RUL thresholds, with hysteresis so a level does not flicker.

A level rises as soon as a value crosses its threshold and falls back only once the value is
past the threshold by the hysteresis margin (SOC: fraction; RUL: seconds).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum


class Level(IntEnum):
    """The one severity scale of the package, shared by the core, the nodes and the monitor.

    Battery warnings: SOC or RUL below its warning threshold is `WARN`, below its critical one
    `CRITICAL`. The estimate's status: `OK`, `WARN` (a gap, a re-initialisation) or `CRITICAL`
    (no valid estimate). The nodes' diagnostics map onto it (DiagnosticStatus OK, WARN, ERROR;
    STALE counts as WARN). The values are those of the messages' constants:
    `EodPrediction.WARNING_NONE/LOW/CRITICAL`, `SocEstimate.STATUS_OK/WARN/ERROR` and the
    DiagnosticStatus levels OK/WARN/ERROR.
    """

    OK = 0
    WARN = 1
    CRITICAL = 2

    @property
    def label(self) -> str:
        """Lower-case name, as diagnostics values show it."""
        return self.name.lower()


@dataclass(frozen=True)
class Thresholds:
    """Warn below `warn`, critical below `critical` (critical <= warn), release `hysteresis` above."""

    warn: float
    critical: float
    hysteresis: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.warn) and math.isfinite(self.critical)):
            msg = f'thresholds must be finite, got warn={self.warn}, critical={self.critical}'
            raise ValueError(msg)
        if self.critical > self.warn:
            msg = f'critical threshold {self.critical} must not exceed warn threshold {self.warn}'
            raise ValueError(msg)
        if not self.hysteresis >= 0:
            msg = f'hysteresis must be >= 0, got {self.hysteresis}'
            raise ValueError(msg)


class LevelWithHysteresis:
    """Tracks the warning level of one quantity whose low values are bad."""

    def __init__(self, thresholds: Thresholds) -> None:
        self.thresholds = thresholds
        self.level = Level.OK

    def update(self, value: float) -> Level:
        """Take a new value (NaN leaves the level as it is); return the level."""
        if math.isnan(value):
            return self.level
        th = self.thresholds
        # The line that ends a level is raised by the hysteresis while that level holds.
        critical_line = th.critical + (th.hysteresis if self.level >= Level.CRITICAL else 0.0)
        warn_line = th.warn + (th.hysteresis if self.level >= Level.WARN else 0.0)
        self.level = (Level.CRITICAL if value < critical_line
                      else Level.WARN if value < warn_line else Level.OK)
        return self.level

    def band(self) -> tuple[float, float]:
        """`(lo, hi)`: `update(v)` keeps the present level for exactly the `v` in [lo, hi)."""
        th = self.thresholds
        if self.level >= Level.CRITICAL:
            return -math.inf, th.critical + th.hysteresis
        if self.level == Level.WARN:
            return th.critical, th.warn + th.hysteresis
        return th.warn, math.inf


# How a level reads in the warning messages ("SOC 12.0% critical").
_WORDS = {Level.OK: 'ok', Level.WARN: 'low', Level.CRITICAL: 'critical'}

RUL_STATISTICS = ('mean', 'lower')


@dataclass(frozen=True)
class WarningConfig:
    """Thresholds of one battery's warnings.

    RUL is compared after taking off `rul_reserve_s`, the time the aircraft still needs once it
    decides to come back (e.g. to return home and land), so `rul.warn` and `rul.critical` are
    margins over that reserve. `rul_statistic` says which RUL is compared: the prediction's mean,
    or its lower bound (the cautious choice; the mean is used where a method gives no bound).
    """

    soc: Thresholds
    rul: Thresholds
    rul_reserve_s: float = 0.0
    rul_statistic: str = 'lower'

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rul_reserve_s) and self.rul_reserve_s >= 0):
            msg = f'rul_reserve_s must be finite and >= 0, got {self.rul_reserve_s}'
            raise ValueError(msg)
        if self.rul_statistic not in RUL_STATISTICS:
            msg = f'rul_statistic must be one of {RUL_STATISTICS}, got {self.rul_statistic!r}'
            raise ValueError(msg)


class BatteryWarnings:
    """The warning level of one battery from its SOC and its RUL, each with hysteresis.

    The level is the worse of the two; `message` says which quantity set it.
    """

    def __init__(self, config: WarningConfig) -> None:
        self.config = config
        self._soc = LevelWithHysteresis(config.soc)
        self._rul = LevelWithHysteresis(config.rul)
        self.soc = math.nan
        self.rul_margin_s = math.nan

    @property
    def soc_level(self) -> Level:
        """Level from SOC alone."""
        return self._soc.level

    @property
    def rul_level(self) -> Level:
        """Level from RUL alone."""
        return self._rul.level

    @property
    def level(self) -> Level:
        """The worse of the SOC and RUL levels."""
        return max(self._soc.level, self._rul.level)

    def update_soc(self, soc: float) -> Level:
        """Take an SOC estimate (fraction); return the combined level."""
        if not math.isnan(soc):
            self.soc = soc
        self._soc.update(soc)
        return self.level

    def update_rul(self, rul_mean_s: float, rul_lower_s: float = math.nan) -> Level:
        """Take a RUL prediction (s); return the combined level."""
        rul = rul_lower_s if (self.config.rul_statistic == 'lower'
                              and math.isfinite(rul_lower_s)) else rul_mean_s
        margin = rul - self.config.rul_reserve_s
        if not math.isnan(margin):
            self.rul_margin_s = margin
        self._rul.update(margin)
        return self.level

    @property
    def message(self) -> str:
        """Why the level is not ok ('' when it is)."""
        parts = []
        if self._soc.level:
            parts.append(f'SOC {self.soc:.1%} {_WORDS[self._soc.level]} (threshold '
                         f'{self._line(self.config.soc, self._soc.level):.0%})')
        if self._rul.level:
            reserve = (f' after the {self.config.rul_reserve_s:.0f} s reserve'
                       if self.config.rul_reserve_s else '')
            parts.append(f'RUL {self.config.rul_statistic} {self.rul_margin_s:.0f} s{reserve} '
                         f'{_WORDS[self._rul.level]} (threshold '
                         f'{self._line(self.config.rul, self._rul.level):.0f} s)')
        return '; '.join(parts)

    @staticmethod
    def _line(th: Thresholds, level: int) -> float:
        return th.critical if level >= Level.CRITICAL else th.warn
