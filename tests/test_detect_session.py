"""Opening a model: execution providers from the config, and one vocabulary for the knobs."""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import onnxruntime as ort
import pytest

from sard.cli.main import main
from sard.config import parse_config
from sard.config.detect import DetectConfig
from sard.detect.detector import Detector, Settings
from sard.detect.session import file_session
from sard.detect.synthetic import constant_head_model, tiny_manifest
from sard.errors import ConfigError, ModelError

MISSING = "NoSuchExecutionProvider"


@pytest.fixture
def model(tmp_path: Path) -> Path:
    return constant_head_model(tmp_path / "m.onnx", [[32, 32, 16, 16, 0.9, 0.9, 0.0]],
                               manifest=tiny_manifest())  # fmt: skip


def test_the_default_providers_are_the_cpu_and_run_a_frame(model: Path) -> None:
    det = Detector.from_config(DetectConfig(model=str(model), threads=1))
    assert det.session.get_providers() == ["CPUExecutionProvider"]
    assert DetectConfig().providers == ["CPUExecutionProvider"]


def test_configured_providers_reach_the_session(model: Path) -> None:
    cfg = parse_config({"detect": {"model": str(model), "providers": ["CPUExecutionProvider"]}})
    assert Detector.from_config(cfg.detect).session.get_providers() == ["CPUExecutionProvider"]


def test_an_unavailable_provider_fails_the_load_in_one_line_listing_those_there_are(
    model: Path,
) -> None:
    cfg = DetectConfig(model=str(model), providers=[MISSING, "CPUExecutionProvider"])
    with pytest.raises(ModelError) as info:
        Detector.from_config(cfg)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(f"detect.providers: {MISSING} not available")
    for name in ort.get_available_providers():
        assert name in text
    with pytest.raises(ModelError, match=MISSING):  # `sard model inspect` opens the same way
        file_session(model, providers=[MISSING])


@pytest.mark.parametrize(
    ("providers", "reason"),
    [
        (["cuda"], "'cuda' is not an execution provider name"),
        ([], "at least 1 item"),
        (["CPUExecutionProvider", "CPUExecutionProvider"], "listed twice"),
    ],
)
def test_provider_names_are_validated(providers: list[str], reason: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config({"detect": {"providers": providers}})
    assert info.value.errors[0].startswith("detect.providers: ")
    assert reason in info.value.errors[0]


def test_the_removed_workers_key_says_why_in_one_line() -> None:
    with pytest.raises(ConfigError) as info:
        parse_config({"detect": {"workers": 2}})
    (line,) = info.value.errors
    assert line.startswith("detect.workers: removed: ")
    assert "one frame at a time" in line and "detect.threads" in line
    with pytest.raises(ConfigError, match="unknown key"):  # other unknown keys as before
        parse_config({"detect": {"wrokers": 2}})


def test_settings_use_the_config_names_types_and_defaults() -> None:
    hints = typing.get_type_hints(Settings)
    default = DetectConfig()
    for f in dataclasses.fields(Settings):
        assert f.name in DetectConfig.model_fields, f.name
        assert hints[f.name] == DetectConfig.model_fields[f.name].annotation, f.name
        assert f.default == getattr(default, f.name), f.name


def test_settings_from_config_copy_every_knob() -> None:
    cfg = DetectConfig(
        conf=0.5, iou=0.6, tiling="2x3", tile_overlap=0.3, max_tiles=4, full_frame_pass=False,
        min_person_px=20.0, max_detections=7, tile_merge="nms", merge_threshold=0.7,
        rect=False, uint8_input=True,
    )  # fmt: skip
    s = Settings.from_config(cfg)
    assert {f.name: getattr(s, f.name) for f in dataclasses.fields(s)} == {
        f.name: getattr(cfg, f.name) for f in dataclasses.fields(s)
    }
    assert s != Settings()


@pytest.mark.parametrize("command", ["detect", "bench"])
def test_the_cli_opens_the_configured_providers(
    command: str, model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "sard.toml"
    config.write_text(f'[detect]\nproviders = ["{MISSING}"]\n', encoding="utf-8")
    args = ["x.png"] if command == "detect" else ["--sizes", "64", "--modes", "fp32"]
    code = main([command, *args, "--model", str(model), "--config", str(config)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith(f"sard: error: detect.providers: {MISSING} not available"), err
    assert len(err.splitlines()) == 1
