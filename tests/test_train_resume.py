"""`sard model train --resume`: finished stages are skipped, an interrupted one continues.

Ultralytics cannot run here (torch is kept out of CI), so the `yolo` the plan runs is a small
executable that records its command line, writes the checkpoint or export the real one would,
and can be told to die mid-stage; sard's side — subprocesses, markers, the commands chosen on
resume, the manifest and card at the end — is the real code.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from train_support import run_train_cli, train_inputs

from sard.errors import RuntimeFailure
from sard.train.recipe import DONE_MARKER

FAKE_YOLO = f"""#!{sys.executable}
import json, os, sys
from pathlib import Path
args = sys.argv[1:]
with open(os.environ["FAKE_YOLO_LOG"], "a") as log:
    log.write(json.dumps(args) + "\\n")
kv = dict(a.split("=", 1) for a in args if "=" in a)
if args[:2] == ["detect", "train"]:
    resumed = "resume" in args
    last = Path(kv["model"]) if resumed else Path(kv["project"]) / kv["name"] / "weights/last.pt"
    last.parent.mkdir(parents=True, exist_ok=True)
    last.write_bytes(b"checkpoint")
    die_in = os.environ.get("FAKE_YOLO_DIE_IN")
    if die_in and not resumed and die_in in last.as_posix():
        sys.exit(3)  # killed mid-stage: a last.pt is left, the stage is not finished
elif args[0] == "export":
    Path(kv["model"]).with_suffix(".onnx").write_bytes(b"onnx")
"""


@pytest.fixture
def setup(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[list[str], Path, Path]:
    yolo = tmp_path / "bin" / "yolo"
    yolo.parent.mkdir()
    yolo.write_text(FAKE_YOLO)
    yolo.chmod(0o755)
    data, weights = train_inputs(tmp_path)
    log = tmp_path / "calls.jsonl"
    monkeypatch.setenv("FAKE_YOLO_LOG", str(log))
    runs = tmp_path / "runs"
    argv = ["model", "train", "--data", str(data), "--stage2", str(data), "--from", str(weights),
            "--project", str(runs), "--name", "rgb", "--yolo", str(yolo)]  # fmt: skip
    return argv, runs, log


def _calls(log: Path) -> list[list[str]]:
    return [json.loads(line) for line in log.read_text().splitlines()]


def test_an_interrupted_stage_resumes_and_a_finished_one_is_skipped(
    setup: tuple[list[str], Path, Path],
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    argv, runs, log = setup
    monkeypatch.setenv("FAKE_YOLO_DIE_IN", "rgb-stage2")
    with pytest.raises(RuntimeFailure, match="train-stage2 failed with exit code 3"):
        run_train_cli(argv)
    assert (runs / "rgb-stage1" / DONE_MARKER).is_file()
    assert not (runs / "rgb-stage2" / DONE_MARKER).exists()
    assert len(_calls(log)) == 2

    assert run_train_cli([*argv, "--resume", "--dry-run"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0] == "# train-stage1: finished earlier, skipped"
    assert printed[1].endswith(f"detect train resume model={runs}/rgb-stage2/weights/last.pt")
    assert len(_calls(log)) == 2  # a dry run runs nothing

    assert run_train_cli([*argv, "--resume"]) == 0
    resumed = _calls(log)[2:]
    assert resumed[0] == ["detect", "train", "resume", f"model={runs}/rgb-stage2/weights/last.pt"]
    assert resumed[1][0] == "export"
    assert len(resumed) == 2  # stage 1 was not trained again
    assert (runs / "rgb-stage2" / DONE_MARKER).is_file()
    assert (runs / "rgb" / "export" / "rgb.json").is_file()

    assert (
        run_train_cli([*argv, "--resume"]) == 0
    )  # everything finished: only the export runs again
    assert [c[0] for c in _calls(log)[4:]] == ["export"]


def test_without_resume_every_stage_starts_over(setup: tuple[list[str], Path, Path]) -> None:
    argv, _, log = setup
    assert run_train_cli(argv) == 0
    assert run_train_cli(argv) == 0
    trains = [c for c in _calls(log) if c[:2] == ["detect", "train"]]
    assert len(trains) == 4 and not any("resume" in c for c in trains)


def test_a_stage_killed_on_a_rerun_is_not_taken_for_finished(
    setup: tuple[list[str], Path, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    argv, runs, log = setup
    assert run_train_cli(argv) == 0  # a whole run: both stages marked finished
    monkeypatch.setenv("FAKE_YOLO_DIE_IN", "rgb-stage1")
    with pytest.raises(RuntimeFailure, match="train-stage1 failed"):
        run_train_cli(argv)  # trained again from scratch, killed in stage 1
    monkeypatch.delenv("FAKE_YOLO_DIE_IN")
    assert run_train_cli([*argv, "--resume"]) == 0
    resumed = _calls(log)[4:]
    assert resumed[0] == ["detect", "train", "resume", f"model={runs}/rgb-stage1/weights/last.pt"]
    # stage 2 trained on the old stage 1: its marker and last.pt are stale, so it starts over
    assert resumed[1][:2] == ["detect", "train"] and "resume" not in resumed[1]
    assert f"model={runs}/rgb-stage1/weights/last.pt" in resumed[1]


def test_resume_of_a_stage_never_started_runs_it_from_the_beginning(
    setup: tuple[list[str], Path, Path],
) -> None:
    argv, runs, log = setup
    assert run_train_cli([*argv, "--resume"]) == 0
    trains = [c for c in _calls(log) if c[:2] == ["detect", "train"]]
    assert len(trains) == 2 and not any("resume" in c for c in trains)
    assert f"model={runs}/rgb-stage1/weights/last.pt" in trains[1]
