"""`sard check` agrees with `sard run`: both run `sard.service.preflight`, before any model load.

The three configs of issue 16 §4 (a webhook without its secret, a model that does not exist, a
video file that does not exist) were passed by `check` while `run` loaded the model and then
exited 2 (or never saw the camera). Now `check` exits 2 on each, and `run` refuses each with the
same lines before it loads anything.
"""

from __future__ import annotations

import base64
import json
import os
import secrets
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from sard.cli.main import main
from sard.config import SardConfig
from sard.service.preflight import preflight

SECRET = "whsec_" + base64.b64encode(secrets.token_bytes(32)).decode()


@pytest.fixture(autouse=True)
def _no_secret(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SARD_WEBHOOK_SECRET", raising=False)
    monkeypatch.delenv("CREDENTIALS_DIRECTORY", raising=False)
    monkeypatch.delenv("SARD_MODEL", raising=False)


@pytest.fixture
def images(tmp_path: Path) -> Path:
    """A folder with one image: a camera source that opens."""
    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "0001.png"), np.zeros((48, 64, 3), np.uint8))
    return folder


def _config(tmp_path: Path, name: str, body: str) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(body, encoding="utf-8")
    return path


def _issue_configs(tmp_path: Path, images: Path) -> dict[str, tuple[Path, str]]:
    """The three configs of the issue, each with the one line it must be refused with."""
    camera = f'[camera]\nsource = "{images}"\n'
    return {
        "secret": (
            _config(
                tmp_path, "secret", camera + '[alerts]\nwebhook_url = "http://127.0.0.1:9/a"\n'
            ),
            "alerts.webhook_url: needs a signing secret: set $SARD_WEBHOOK_SECRET",
        ),
        "model": (
            _config(tmp_path, "model", camera + '[detect]\nmodel = "/nonexistent/model.onnx"\n'),
            "detect.model: no such file: /nonexistent/model.onnx",
        ),
        "video": (
            _config(tmp_path, "video", f'[camera]\nsource = "{tmp_path / "missing.mp4"}"\n'),
            f"camera.source: camera source {tmp_path / 'missing.mp4'}: no such file or folder",
        ),
    }


@pytest.mark.parametrize("case", ["secret", "model", "video"])
def test_check_refuses_what_run_refuses(
    case: str, tmp_path: Path, images: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, expected = _issue_configs(tmp_path, images)[case]
    assert main(["check", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert len(err.splitlines()) == 1 and err.startswith(f"sard: error: {path}: {expected}"), err
    assert main(["check", "--json", str(path)]) == 2
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] is False and len(report["errors"]) == 1
    assert report["errors"][0].startswith(expected)


def test_run_refuses_the_same_configs_with_the_same_lines_before_the_model_loads(
    tmp_path: Path, images: Path
) -> None:
    env = {"PATH": "/usr/bin:/bin", "STATE_DIRECTORY": str(tmp_path / "state"),
           "HOME": str(tmp_path)}  # fmt: skip

    def sard(*argv: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "sard", *argv],
            check=False, capture_output=True, text=True, timeout=60, cwd=tmp_path, env=env,
        )  # fmt: skip

    for path, expected in _issue_configs(tmp_path, images).values():
        checked, ran = sard("check", str(path)), sard("run", "--config", str(path))
        assert (checked.returncode, ran.returncode) == (2, 2), ran.stderr
        assert ran.stderr == checked.stderr and f"{path}: {expected}" in ran.stderr
        assert "detector_loaded" not in ran.stdout  # refused before the model loaded
        assert not (tmp_path / "state").exists()  # and before the state lock


def test_a_config_run_starts_with_is_ok(
    tmp_path: Path, images: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("SARD_WEBHOOK_SECRET", SECRET)
    path, _ = _issue_configs(tmp_path, images)["secret"]
    assert preflight(SardConfig.model_validate({"camera": {"source": str(images)}})).ok
    assert main(["check", str(path)]) == 0


def test_dem_files_that_do_not_open_and_an_ellipsoidal_dem_are_errors(
    tmp_path: Path, images: Path
) -> None:
    camera = {"source": str(images)}
    missing = SardConfig.model_validate(
        {"camera": camera, "geo": {"dem": [str(tmp_path / "alps.tif")]}}
    )
    assert preflight(missing).errors == [
        f"geo.dem: {tmp_path / 'alps.tif'}: no such DEM file or directory"
    ]
    (tmp_path / "N46E007.hgt").write_bytes(b"\0" * (1201 * 1201 * 2))
    ok = SardConfig.model_validate({"camera": camera, "geo": {"dem": [str(tmp_path)]}})
    assert preflight(ok).ok
    ellipsoid = SardConfig.model_validate(
        {"camera": camera, "geo": {"dem": [str(tmp_path)], "dem_vertical_datum": "ellipsoid"}}
    )
    (line,) = preflight(ellipsoid).errors
    assert line.startswith("geo.dem_vertical_datum: 'ellipsoid' DEM heights cannot be compared")


def test_a_secret_that_is_no_signing_key_is_an_error(
    tmp_path: Path, images: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    credentials = tmp_path / "creds"
    credentials.mkdir()
    (credentials / "webhook_secret").write_text("hunter2\n", encoding="utf-8")
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(credentials))
    cfg = SardConfig.model_validate(
        {"camera": {"source": str(images)}, "alerts": {"webhook_url": "http://127.0.0.1:9/a"}}
    )
    found = preflight(cfg)
    assert len(found.errors) == 1
    assert found.errors[0].startswith("credential webhook_secret: must be 'whsec_'")


def test_devices_and_streams_that_may_appear_later_are_warnings(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for source in ("/dev/video99", "rtsp://user:pw@127.0.0.1:9/cam", "mavlink"):
        path = _config(
            tmp_path,
            "later",
            f'[camera]\nsource = "{source}"\n'
            '[telemetry]\nconnect = "serial:///dev/ttyNOPE0:921600"\n',
        )
        assert main(["check", str(path)]) == 0
        out, err = capsys.readouterr()
        assert out == f"{path}: ok\n"
        lines = err.splitlines()
        assert len(lines) == 2 and all(ln.startswith(f"sard: warning: {path}: ") for ln in lines)
        assert "pw" not in err  # the camera's credentials never printed
        assert main(["check", "--json", str(path)]) == 0
        report = json.loads(capsys.readouterr().out)
        assert report["ok"] is True and report["errors"] == [] and len(report["warnings"]) == 2


@pytest.mark.parametrize("url", ["udpin://192.0.2.1:14540", "tcpin://192.0.2.1:5760"])
def test_a_link_address_not_of_this_machine_is_an_error(images: Path, url: str) -> None:
    cfg = SardConfig.model_validate(
        {"camera": {"source": str(images)}, "telemetry": {"connect": url}}
    )
    found = preflight(cfg)
    assert len(found.errors) == 1
    assert found.errors[0].startswith("telemetry.connect: cannot listen on 192.0.2.1")


def test_an_undecodable_video_is_an_error(tmp_path: Path) -> None:
    video = tmp_path / "clip.mp4"
    video.write_bytes(os.urandom(2048))
    found = preflight(SardConfig.model_validate({"camera": {"source": str(video)}}))
    assert found.errors == [f"camera.source: {video}: cannot decode this video"]
