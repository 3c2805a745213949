"""Battery identification from HPPC tests, ROS-free: what `bhm-identify` runs.

The equations: docs/equations.md, HPPC identification.

- `readers`: test files (CSV recordings, rosbag2, Arbin/BTC exports) into a `Recording`.
- `segment`: rests, steps and pulses from the current; full charges, SOC, capacity runs.
- `ocv_fit`: OCV from rest voltages (and a slow-discharge shape), monotone table, polynomial.
- `rc_fit`: R0 from pulse edges, RC branches by variable-projection least squares.
- `hppc`: the pipeline (`identify_hppc`) and its results (`Identification`).
- `battery_file`: the battery file of a result (`battery_document`), written through the
  model's battery-file schema.
- `report`: the re-simulation with the product's models (`validate`) and the fit report.
- `protocol`: synthetic HPPC tests run on the product's models (round-trip tests).
- `plot`: the figure (matplotlib, imported on use).
"""
