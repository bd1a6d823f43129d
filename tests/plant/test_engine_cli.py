"""``duallane engine``: output tables and the handling of bad arguments."""

from __future__ import annotations

import pytest

from deploy.cli import main


def test_operating_line_markdown(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["engine", "--operating-line", "--markdown", "--points", "4"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 + 4
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert header[:4] == ["load %", "load MW", "Ngg rpm", "Npt rpm"]
    rows = [[float(c) for c in line.strip("|").split("|")] for line in lines[2:]]
    assert [r[0] for r in rows] == pytest.approx([0.0, 100 / 3, 200 / 3, 100.0], abs=0.05)
    wf = [r[header.index("Wf kg/s")] for r in rows]
    assert wf == sorted(wf)
    for r in rows:  # shaft power balance columns, in %
        assert abs(r[-1]) < 0.1 and abs(r[-2]) < 0.1


def test_design_point_and_params_file(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "engine.toml"
    f.write_text("[engine]\nrated_power_w = 12.0e6\nwf_full_load_kgps = 0.70\n")
    assert main(["engine", "--design-point", "--params", str(f)]) == 0
    out = capsys.readouterr().out
    assert "rated electrical power" in out and "12.00" in out


@pytest.mark.parametrize("argv, message", [
    (["--operating-line", "--points", "1"], "--points"),
    (["--operating-line", "--health", "comp_eff=abc"], "comp_eff"),
    (["--operating-line", "--health", "fan_eff=0.9"], "unknown"),
    (["--operating-line", "--t0-k", "nan"], "--t0-k"),
    (["--operating-line", "--p0-pa", "1000"], "p0_pa"),
    (["--operating-line", "--npt-rpm", "100"], "npt_rpm"),
])
def test_bad_arguments_exit_2_with_one_line(argv, message,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["engine", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err


def test_bad_params_file_names_the_field(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "engine.toml"
    f.write_text("[engine]\npr_design = 'high'\n")
    assert main(["engine", "--design-point", "--params", str(f)]) == 2
    err = capsys.readouterr().err
    assert "engine.pr_design" in err and str(f) in err
    f.write_text("[engine]\neta_ct_design = 1.5\n")
    assert main(["engine", "--design-point", "--params", str(f)]) == 2
    assert "eta_ct_design" in capsys.readouterr().err
    assert main(["engine", "--design-point", "--params", str(tmp_path / "none.toml")]) == 2


def test_no_action_is_an_argparse_error() -> None:
    with pytest.raises(SystemExit) as exc:
        main(["engine"])
    assert exc.value.code == 2


def test_docs_carry_the_current_operating_line(capsys: pytest.CaptureFixture[str]) -> None:
    """docs/engine.md pastes the output of the command; it must not drift from the model."""
    from pathlib import Path

    doc = Path(__file__).resolve().parents[2] / "docs" / "engine.md"
    assert main(["engine", "--operating-line", "--markdown"]) == 0
    table = capsys.readouterr().out.strip()
    assert table in doc.read_text()
    assert main(["engine", "--design-point", "--markdown"]) == 0
    assert capsys.readouterr().out.strip() in doc.read_text()
