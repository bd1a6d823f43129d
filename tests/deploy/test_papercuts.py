"""What a new user trips over first: refused runs, export paths, report of an in-process
run, the help texts, the calibration's default output, "did you mean", missing extras."""

from __future__ import annotations

import argparse
import socket
import sys
from pathlib import Path

import pytest

from deploy.cli import main as cli
from deploy.exitcodes import ExitCode
from instruments.bench import BENCHMARKS


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short in-process run without --record and without plots."""
    out = tmp_path_factory.mktemp("papercuts") / "run"
    assert cli(["run", "no_fault", "--duration", "0.3", "--quiet", "--no-plots",
                "--out", str(out)]) == 0
    return out


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_refused_run_leaves_no_output_folder(mode: str, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "runs" / "no_fault"
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        rc = cli(["run", "no_fault", "--mode", mode, "--endpoint", f"tcp/127.0.0.1:{port}",
                  "--out", str(out)])
    assert rc == ExitCode.USAGE and "taken" in _one_line(capsys)
    assert not (tmp_path / "runs").exists()  # nor its parent


def test_export_to_mat_writes_the_name_given_or_refuses(run_dir: Path, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    wrong = tmp_path / "x.txt"
    assert cli(["export", str(run_dir), "--to", "mat", str(wrong)]) == ExitCode.USAGE
    assert ".mat" in _one_line(capsys)
    assert list(tmp_path.iterdir()) == []  # neither x.txt nor x.txt.mat
    good = tmp_path / "x.mat"
    assert cli(["export", str(run_dir), "--to", "mat", str(good)]) == 0
    assert [p.name for p in tmp_path.iterdir()] == ["x.mat"]


@pytest.mark.parametrize("fmt, name", [("csv", "a/b/csv"), ("mat", "a/b/run.mat")])
def test_export_refuses_missing_parent_folders(fmt: str, name: str, run_dir: Path,
                                               tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert cli(["export", str(run_dir), "--to", fmt, str(tmp_path / name)]) == ExitCode.USAGE
    assert "does not exist" in _one_line(capsys)
    assert not (tmp_path / "a").exists()
    # the output folder itself (csv) is made when its parent exists
    if fmt == "csv":
        assert cli(["export", str(run_dir), "--to", "csv", str(tmp_path / "csv")]) == 0
        assert (tmp_path / "csv" / "plant_truth.csv").is_file()


def test_a_missing_extra_is_one_line_naming_it(run_dir: Path, tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow: ModuleNotFoundError
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    out = tmp_path / "pq"
    assert cli(["export", str(run_dir), "--to", "parquet", str(out)]) == ExitCode.USAGE
    assert "install duallane[parquet]" in _one_line(capsys)
    assert not out.exists()


def test_the_cli_names_the_extra_of_an_unguarded_optional_import(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import deploy.cli.run

    def needs_distributed(args: argparse.Namespace) -> int:
        import distributed  # noqa: F401

        return 0

    monkeypatch.setitem(sys.modules, "distributed", None)
    monkeypatch.setattr(deploy.cli.run, "main", needs_distributed)
    assert cli(["run", "no_fault"]) == ExitCode.USAGE
    assert "install duallane[cluster]" in _one_line(capsys)


def test_report_draws_an_inprocess_run_without_a_recording(run_dir: Path, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]
                                                           ) -> None:
    assert not (run_dir / "recording.mcap").exists()
    out = tmp_path / "plots"
    assert cli(["report", str(run_dir), "--out", str(out)]) == 0
    assert {"npt.png", "fuel.png", "signals.png"} <= {p.name for p in out.iterdir()}
    assert "from " in capsys.readouterr().out


def test_the_top_level_help_describes_the_tool(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        cli(["--help"])
    text = capsys.readouterr().out
    assert "dual-lane gas-turbine controller" in text and "``" not in text


def test_bench_help_lists_every_benchmark(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        cli(["bench", "--help"])
    description = capsys.readouterr().out.split("\n\n")[1]
    assert description.replace("\n", " ").split(": ", 1)[1].split(", ") == list(BENCHMARKS)
    with pytest.raises(SystemExit):
        cli(["--help"])
    top = " ".join(capsys.readouterr().out.split())
    assert f"bench benchmarks: {', '.join(BENCHMARKS)}" in top


def test_calibrate_writes_to_its_data_folder_unless_asked(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    import instruments.calibrate as cal
    from bus.signals import SIGNALS
    from supervisor.config import DEFAULT_THRESHOLDS_PATH, load_thresholds

    shipped = Path(DEFAULT_THRESHOLDS_PATH).read_bytes()
    th = load_thresholds()
    stats = {s: {"r_max": 1.0, "hard_reachable": True, "hard_bias_5pct_r": 9.0,
                 "sigma_cc_measured": 1.0} for s in SIGNALS}
    report = {"stats": stats, "frames": 10, "hours": 0.01, "session": {"cases_run": 1},
              "replay_confirmed": {}, "false_alarms_per_engine_hour": 0.0}
    monkeypatch.setattr(cal, "calibrate", lambda *a, **k: (th, report))

    def parse(*argv: str) -> argparse.Namespace:
        p = argparse.ArgumentParser()
        cal.configure(p)
        return p.parse_args(list(argv))

    data = tmp_path / "cal"
    data.mkdir()
    assert cal.main(parse("--data", str(data))) == 0
    assert (data / "thresholds.toml").is_file()
    assert load_thresholds(data / "thresholds.toml").signals == th.signals
    assert Path(DEFAULT_THRESHOLDS_PATH).read_bytes() == shipped  # untouched
    assert f"wrote {data / 'thresholds.toml'}" in capsys.readouterr().out
    assert cal.thresholds_out(parse("--install")) == Path(DEFAULT_THRESHOLDS_PATH)
    assert cal.thresholds_out(parse("--out", "x.toml")) == Path("x.toml")
    with pytest.raises(SystemExit):
        parse("--out", "x.toml", "--install")


@pytest.mark.parametrize("argv, suggestion", [
    (["run", "no_faults"], "'no_fault'"),
    (["node", "lane_a", "--scenario", "no_fault"], "'lane_A'"),
    (["run", "no_fault", "--nodes", "plant,lane_a"], "'lane_A'"),
    (["bench", "latenc"], "'latency'"),
    (["runn", "no_fault"], "'run'"),
    (["campaign", "campaigns/smok.toml", "--out", "never"], "'campaigns/smoke.toml'"),
])
def test_unknown_names_get_did_you_mean(argv: list[str], suggestion: str,
                                        monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(Path(__file__).resolve().parents[2])  # campaigns/ is there
    try:
        rc = cli(argv)
    except SystemExit as stop:  # argparse's own errors
        rc = stop.code
    assert rc == ExitCode.USAGE
    assert f"did you mean {suggestion}?" in capsys.readouterr().err


def test_the_message_counts_add_up() -> None:
    from deploy.outputs.recorded import messages_said

    facts = {"messages": 1115, "recorder_rejects": {"lane/A/command": 2}}
    assert messages_said(1122, facts) == ("1122 messages recorded: 1115 in the outputs, "
                                          "5 node reports, 2 rejected")
    assert messages_said(1116, {"messages": 1115, "recorder_rejects": {}}) == (
        "1116 messages recorded: 1115 in the outputs, 1 node report")
    assert messages_said(0, facts) == "1115 messages in the outputs"  # not known
