"""The CLI contract: subcommands listed, one-line errors, documented exit codes, docs current."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import structlog
from data_support import PAPER_MEASUREMENTS

from sard.cli import check as check_cmd
from sard.cli.docs import cli_markdown
from sard.cli.main import main
from sard.logs import configure_logging

REPO = Path(__file__).resolve().parents[1]


def test_help_lists_subcommands(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    assert "check" in capsys.readouterr().out


def test_no_command_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2


def test_unknown_command_is_one_line_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["frobnicate"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sard: error:")


def test_check_lists_every_error_with_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[camera]\nfps = -1\nzoom = 2\n[geo]\nsigma_gps_m = nan\n", encoding="utf-8")
    assert main(["check", str(cfg)]) == 2
    err = capsys.readouterr().err
    for path in ("camera.fps", "camera.zoom", "geo.sigma_gps_m"):
        assert f"{cfg}: {path}:" in err
    assert "Traceback" not in err
    assert main(["check", "--json", str(cfg)]) == 2
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is False and len(out["errors"]) == 3


def test_check_takes_the_config_as_every_command_spells_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    example = str(REPO / "docs" / "sard.example.toml")
    assert main(["check", "--config", example]) == 0
    assert capsys.readouterr().out.strip() == f"{example}: ok"
    assert main(["check", example, "--config", example]) == 0
    capsys.readouterr()
    other = tmp_path / "other.toml"
    assert main(["check", example, "--config", str(other)]) == 2
    assert "two configs given" in capsys.readouterr().err
    assert main(["check"]) == 2
    assert "name the config" in capsys.readouterr().err


_BAD = "[camera]\nfps = -1\nzoom = 2\n[geo]\nsigma_gps_m = nan\n"


@pytest.mark.parametrize(
    "argv",
    [
        ["health", "--json"],
        ["geolocate", "--input", "-"],
        ["calibrate", "--input", "-", "--target", "0,0"],
        ["replay", "--video", "v.mp4", "--srt", "v.srt"],
        ["detect", "x.jpg"],
    ],
    ids=lambda a: a[0],
)
def test_every_command_lists_every_config_error(
    argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text(_BAD, encoding="utf-8")
    assert main([*argv, "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 3, err
    for line, path in zip(lines, ("camera.fps", "camera.zoom", "geo.sigma_gps_m"), strict=True):
        assert line.startswith(f"sard: error: {cfg}: {path}:")
    assert "more)" not in err


def test_check_accepts_the_example(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", str(REPO / "docs" / "sard.example.toml")]) == 0
    assert capsys.readouterr().out.strip().endswith(": ok")


def test_internal_error_is_one_line_exit_1(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def explode(_args: object) -> int:
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(check_cmd, "run", explode)
    assert main(["check", "x.toml"]) == 1
    err = capsys.readouterr().err
    assert err == (
        "sard: error: internal error: RuntimeError: disk on fire (run with --debug for details)\n"
    )


def test_console_script_runs_without_traceback(tmp_path: Path) -> None:
    sard = Path(sys.executable).parent / "sard"
    proc = subprocess.run(
        [str(sard), "check", str(tmp_path / "nope.toml")],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"sard: error: {tmp_path / 'nope.toml'}: no such file"


def test_cli_reference_is_current() -> None:
    expected = cli_markdown().rstrip("\n") + "\n"
    assert (REPO / "docs" / "cli.md").read_text(encoding="utf-8") == expected, (
        "docs/cli.md is stale: run `python -m sard.cli.docs > docs/cli.md`"
    )


def test_logs_are_json_lines_with_bound_context(tmp_path: Path) -> None:
    out = tmp_path / "log.jsonl"
    with out.open("w", encoding="utf-8") as stream:
        configure_logging("info", json=True, stream=stream)
        structlog.contextvars.bind_contextvars(session="s1", frame=7)
        try:
            structlog.get_logger("t").info("person_seen", track=3)
            structlog.get_logger("t").debug("hidden")
        finally:
            structlog.contextvars.clear_contextvars()
    configure_logging("warning", stream=sys.stderr)
    lines = out.read_text(encoding="utf-8").splitlines()
    assert len(lines) == 1
    event = json.loads(lines[0])
    assert event["event"] == "person_seen"
    assert (event["session"], event["frame"], event["track"], event["level"]) == (
        "s1",
        7,
        3,
        "info",
    )


def test_closed_stdout_pipe_is_quiet_exit_141(tmp_path: Path) -> None:
    """Output far larger than a pipe buffer, and a reader that leaves after 10 bytes."""
    rows = PAPER_MEASUREMENTS.read_text("utf-8")
    header, *body = rows.splitlines()
    big = tmp_path / "big.csv"
    big.write_text("\n".join([header, *(body * 400)]) + "\n", encoding="utf-8")
    sard = Path(sys.executable).parent / "sard"
    script = (
        f'"{sard}" geolocate --input "{big}" | head -c 10 >/dev/null; echo "${{PIPESTATUS[0]}}"'
    )
    proc = subprocess.run(
        ["bash", "-c", script], capture_output=True, text=True, timeout=120, check=False
    )
    assert proc.stdout.strip() == "141"
    assert "Traceback" not in proc.stderr
    assert "internal error" not in proc.stderr


def test_static_help_matches_each_subcommand_module() -> None:
    """`sard --help` lists commands without importing them; the list must not drift."""
    import argparse

    from sard.cli.main import COMMANDS, build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    registered = {c.dest: c.help for c in sub._choices_actions}
    assert registered == COMMANDS


def test_help_does_not_import_the_heavy_stages() -> None:
    code = (
        "import sys; from sard.cli.main import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "heavy = [m for m in ('onnxruntime', 'onnx', 'mavsdk', 'cv2') if m in sys.modules]\n"
        "print('heavy=' + ','.join(heavy))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert proc.stdout.strip().splitlines()[-1] == "heavy="
