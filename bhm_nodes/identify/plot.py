"""Figure of an identification: measured vs simulated voltage, OCV, parameters vs SOC.

matplotlib is imported inside the function with the Agg backend, so the rest of the package
never needs it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from bhm_nodes.identify.hppc import Identification
from bhm_nodes.identify.report import Simulation


def plot_identification(ident: Identification, sim: Simulation, path: str | Path) -> Path:
    """Write a PNG: voltage and residual over the test, OCV, R0/R_j and tau_j vs SOC."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot as plt

    rec = ident.record
    hours = (rec.time_s - rec.time_s[0]) / 3600.0
    fig = plt.figure(figsize=(14, 9), constrained_layout=True)
    grid = fig.add_gridspec(3, 3)
    ax_v = fig.add_subplot(grid[0, :])
    ax_v.plot(hours, rec.voltage_v, lw=0.8, label='measured')
    ax_v.plot(hours, sim.voltage_v, lw=0.8, label='simulated (battery file)')
    ax_v.set_ylabel('cell voltage, V')
    ax_v.set_title(f'{Path(rec.source).name}: whole-test RMSE {1e3 * sim.rmse_v:.1f} mV')
    ax_v.legend(loc='lower left')
    ax_r = fig.add_subplot(grid[1, :], sharex=ax_v)
    ax_r.plot(hours, 1e3 * sim.residual_v, lw=0.6, color='C3')
    ax_r.set_ylabel('measured - simulated, mV')
    ax_r.set_xlabel('time, h')
    ax_r.grid(alpha=0.3)

    levels = sorted(ident.levels, key=lambda lv: lv.soc)
    soc = np.array([lv.soc for lv in levels])
    ax_o = fig.add_subplot(grid[2, 0])
    s_grid = np.linspace(0.0, 1.0, 301)
    ax_o.plot(s_grid, ident.ocv.voltage(s_grid), lw=1.0, label=f'OCV ({ident.ocv.kind})')
    ax_o.plot([p.soc for p in ident.ocv.points], ident.ocv.corrected_v, 'o', ms=3,
              label='rest voltages (corrected)')
    ax_o.set_xlabel('SOC')
    ax_o.set_ylabel('OCV, V')
    ax_o.legend(fontsize=8)
    ax_p = fig.add_subplot(grid[2, 1])
    ax_p.plot(soc, [1e3 * lv.r0_ohm for lv in levels], 'o-', ms=3, label='R0')
    for j in range(ident.config.n_branches):
        ax_p.plot(soc, [1e3 * lv.r_ohm[j] for lv in levels], 's-', ms=3, label=f'R{j + 1}')
    ax_p.set_xlabel('SOC')
    ax_p.set_ylabel('resistance, mOhm')
    ax_p.set_yscale('log')
    ax_p.legend(fontsize=8)
    ax_t = fig.add_subplot(grid[2, 2])
    for j in range(ident.config.n_branches):
        ax_t.plot(soc, [lv.tau_s[j] for lv in levels], 'o-', ms=3, label=f'tau{j + 1}')
    ax_t.set_xlabel('SOC')
    ax_t.set_ylabel('time constant, s')
    ax_t.set_yscale('log')
    ax_t.legend(fontsize=8)
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
