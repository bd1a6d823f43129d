"""Out-of-sample check of the calibration: thresholds from half the stored cases, the
diagnosis logic replayed on the other half (no engine run; ``instruments.calibrate.load_runs``).

    .venv/bin/python -m studies.calibration_holdout runs/calibration [N]

Prints, for the even-indexed cases as calibration and the odd-indexed ones as test and the
other way round, the test engine-hours and the faults the per-signal diagnosis
(``supervisor.logic.SignalDiagnoser``) confirms on them.
"""

from __future__ import annotations

import sys
from pathlib import Path

from instruments.calibrate import DEFAULT_SPEC, load_runs
from instruments.campaign.execute import case_job
from instruments.campaign.generate import generate
from instruments.campaign.spec import load_spec
from supervisor.calibrate import derive, replay_campaign
from supervisor.config import SupervisorConfig


def main(data: str, n_cases: str | None = None) -> None:
    spec = load_spec(DEFAULT_SPEC)
    jobs = [case_job(c) for c in generate(spec, None if n_cases is None else int(n_cases))]
    runs = load_runs(Path(data), jobs)
    cfg = SupervisorConfig()
    for fit, test in ((0, 1), (1, 0)):
        th, _ = derive([r for r in runs if r["index"] % 2 == fit], cfg, replay=False)
        held = [r for r in runs if r["index"] % 2 == test]
        hours = sum(r["frames"] for r in held) / held[0]["rate"] / 3600.0
        found = replay_campaign(held, th, cfg)
        print(f"fit on {'even' if fit == 0 else 'odd'} cases, test on {len(held)} others "
              f"({hours:.2f} engine-hours): faults confirmed {found}")


if __name__ == "__main__":
    main(*sys.argv[1:])
