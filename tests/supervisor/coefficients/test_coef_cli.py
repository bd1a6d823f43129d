"""``duallane coefficients``: table output and clear errors for bad arguments."""

from __future__ import annotations

from pathlib import Path

import pytest

from deploy.cli import main


def test_table_prints_table2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["coefficients", "--table"]) == 0
    out = capsys.readouterr().out
    assert "E_bias" in out and "0.25" in out and "leak_after_throttle" in out


def test_no_action_is_a_user_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["coefficients"]) == 2
    assert "error" in capsys.readouterr().err


def test_bad_points_and_file_target_are_user_errors(tmp_path: Path) -> None:
    assert main(["coefficients", "--engine", str(tmp_path), "--points", "3"]) == 2
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["coefficients", "--reproduce", str(f), "--quiet"]) == 2
    assert f.read_text() == "x"  # nothing lost
