"""``duallane bench bus --cold``: the caches are evicted between calls (not the numbers)."""

from __future__ import annotations

import json
from pathlib import Path

from deploy.cli import main
from instruments.benchmarks.bus import READERS, _Flush


def test_bench_bus_cold_reports_every_key(tmp_path: Path) -> None:
    out = tmp_path / "bus.json"
    assert main(["bench", "bus", "--cold", "--iterations", "10", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["cold"] is True and res["iterations"] == 10
    assert {r["key"] for r in res["messages"]} == set(READERS)
    assert all(r["decode_p99_us"] >= r["decode_us"] > 0 for r in res["messages"])


def test_flush_writes_a_new_byte_of_every_line_each_time() -> None:
    flush = _Flush(64 * 100)
    flush._buf[:] = b"\xff" * len(flush._buf)
    flush()
    flush()
    lines = [flush._buf[i : i + 64] for i in range(0, len(flush._buf), 64)]
    assert all(line[1] == 0 and line[2] == 0 and line[0] == 0xFF for line in lines)
