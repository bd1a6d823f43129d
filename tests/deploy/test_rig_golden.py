"""The in-process full rig's numbers are pinned: a short deterministic run's every time-series
column and every event, bit for bit, against a digest taken before the rig was sped up.

A speed-up must leave this digest alone. Only a change meant to alter results (a physics,
controller, tuner or diagnosis change, new thresholds or a new message field) may update it;
regenerate it with ``.venv/bin/python tests/deploy/test_rig_golden.py`` and say in the commit
why the numbers moved. The digest covers floats to the last bit. The run takes place in a fresh
interpreter with OpenBLAS's kernels fixed (:data:`BLAS`): the virtual sensor's matrix products go
through BLAS, whose default kernel depends on the CPU (an AVX-512 machine and an AVX2 one differ
in the last bits), so without the pin the digest would follow the CI machine's CPU. It still
holds for one architecture (x86-64 with AVX2 and FMA), numpy build and libm; on another,
regenerate it from the commit before the change under test.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np

from deploy.outputs.files import ColumnSink
from deploy.rig.inprocess import run_scenario
from plant.scenario import scenario_from_table

ROOT = Path(__file__).resolve().parents[2]

# After the supervisor's settling time (10 s): a hard CDP bias on lane A's channel (a lane
# switch), a texh drift on channel 2 and a compressor fouling step, around two load moves.
GOLDEN = """\
name = "golden"
description = "load moves, a component fault, a hard bias and a drift"
duration_s = 22.0
frame_rate_hz = 100.0
seed = 11
[load]
initial_frac = 0.9
changes = [{ t_s = 4.0, frac = 0.6 }, { t_s = 16.0, frac = 0.8, ramp_s = 3.0 }]
[[component_faults]]
param = "comp_eff"
kind = "step"
start_s = 6.0
factor = 0.985
[[sensor_faults]]
signal = "p3"
channel = 1
kind = "bias"
start_s = 12.5
value_pct = -8.0
[[sensor_faults]]
signal = "texh"
channel = 2
kind = "drift"
start_s = 14.0
value_pct = 0.1
"""

DIGEST = "8c220355e39cdf7eb8825748d940aa6fa9317895d5c7d723e08d3597269c657d"
# The sequential test is off by default (docs/diagnosis.md "Small faults"). Turned on
# (``[supervisor.sequential] enabled = true``) the digest is 7634da7c...: the texh drift on
# channel 2 is confirmed at 15.39 s by the test (off: 16.84 s by the cross-check) and isolated
# soft on channel 2 at 17.15 s, reason "sequential" (off: 18.41 s, "triplex").
# Moved only by new columns (plant/sensors/1 and /2: values.lvdt, values.coil; plant/truth:
# values.valve_pos; supervisor/diagnosis: extra.actuator.*): without them the digest is the
# one before, e3dc83be...
# Before that, moved only by new columns
# (truth: values.wc_rel, values.pr_surge, surge_margin_pct, surged;
# virtual/estimate: surge_margin_pct; supervisor/assignment: reacquire): without them the digest
# is the one before, d44cb831...
BLAS = {"OPENBLAS_CORETYPE": "Haswell", "OPENBLAS_NUM_THREADS": "1"}
"""OpenBLAS's kernel and thread count for the golden run (read when numpy loads)."""


def digest() -> str:
    """SHA-256 of the golden run: every column of every key in the order the outputs hold
    them (wall-clock stamps left out) and every event (its wall-clock stamp left out, file
    paths relative to the repository)."""
    sc = scenario_from_table(tomllib.loads(GOLDEN), "golden.toml")
    rec = ColumnSink()
    run_scenario(sc, rec, with_virtual=True, with_supervisor=True)
    h = hashlib.sha256()
    for key, cols in rec.timeseries().items():
        for name, col in cols.items():
            if name == "t_wall":
                continue
            h.update(f"{key}:{name}:{col.dtype.str}:{col.shape}".encode())
            h.update(np.ascontiguousarray(col).tobytes() if col.dtype != object
                     else repr(col.tolist()).encode())
    for ev in rec.events:
        ev = {k: v for k, v in ev.items() if k != "t_wall"}
        h.update(json.dumps(ev, sort_keys=True, default=repr).replace(str(ROOT), "").encode())
    return h.hexdigest()


def golden_digest() -> str:
    """:func:`digest` in a fresh interpreter with :data:`BLAS` set, importing this tree."""
    env = {**os.environ, **BLAS, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, __file__], cwd=ROOT, env=env,
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.split()[-1]


def test_full_rig_numbers_are_unchanged() -> None:
    assert golden_digest() == DIGEST


if __name__ == "__main__":
    print(digest())
