"""Studies: reproductions of the papers on models of their own, outside the runtime.

- :mod:`instruments.studies.paper`: the seed-2 paper's data (Table 1, eq. 17, direction vectors).
- :mod:`instruments.studies.intake`: the simulated intake air path of the seed-2 paper.
- :mod:`instruments.studies.reproduce`: the whole seed-2 chain on it (probing,
  calibration, faults).

They use the general coefficient diagnostics of :mod:`supervisor.coefficients`; no runtime
module (bus, plant, lanes, virtual_sensor, supervisor, deploy) imports them; the
``duallane coefficients`` command runs them, lazily
(tests/supervisor/coefficients/test_coef_cli.py).
"""
