"""Instruments: what measures the rig, apart from the rig itself.

- :mod:`instruments.benchmarks` and :mod:`instruments.bench`: ``duallane bench NAME``;
- :mod:`instruments.campaign`: Monte-Carlo campaigns (``duallane campaign``);
- :mod:`instruments.calibrate`: fault-free campaigns that write thresholds;
- :mod:`instruments.coefficients`: coefficient campaigns and the seed-2 study's tables;
- :mod:`instruments.studies`: reproductions of the papers on models of their own.

Instruments import the runtime (``deploy``, the domain rooms, ``bus``); no runtime module
imports them (``pyproject.toml``, the import-linter contracts). The ``duallane`` entry point
reaches their commands by module name only (``deploy/cli/__init__.py``).
"""
