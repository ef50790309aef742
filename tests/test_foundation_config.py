"""The config contract: strict, bounded, every error listed by path, docs generated from it."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sard.config import SardConfig, load_config, parse_config, read_secret
from sard.config.docs import config_markdown, example_toml
from sard.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]


def errors_of(data: dict[str, object]) -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse_config(data)
    return info.value.errors


def test_defaults_are_valid_and_safe() -> None:
    cfg = SardConfig()
    assert cfg.health.host == "127.0.0.1"
    assert cfg.mavlink.mark == "none"
    assert cfg.alerts.webhook_url is None


def test_three_mistakes_are_all_named() -> None:
    errors = errors_of({"camera": {"fps": 0, "colour": "red"}, "detect": {"conf": float("nan")}})
    assert "camera.fps: must be > 0 (got 0)" in errors
    assert "camera.colour: unknown key" in errors
    assert any(e.startswith("detect.conf: must be a finite number") for e in errors)
    assert len(errors) == 3


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        ({"bogus": {}}, "bogus: unknown key"),
        ({"camera": {"width": -640}}, "camera.width: must be > 0"),
        ({"camera": {"hfov_deg": math.inf}}, "camera.hfov_deg: must be a finite number"),
        ({"camera": {"width": "wide"}}, "camera.width: input should be a valid integer"),
        ({"camera": {"distortion": [0.1, math.nan]}}, "camera.distortion[1]: must be a finite"),
        ({"camera": {"fx": 1000.0}}, "camera: fx and fy must be given together"),
        ({"detect": {"tiling": "3by3"}}, "detect.tiling: must be 'off', 'auto' or 'RxC'"),
        ({"health": {"host": "0.0.0.0"}}, "health.host: must be a loopback address"),
        ({"track": {"confirm_hits": 6}}, "track: confirm_hits must be <= confirm_window"),
        ({"alerts": {"webhook_secret": "x"}}, "alerts.webhook_secret: unknown key"),
        ({"alerts": {"webhook_url": "ftp://x"}}, "alerts.webhook_url: URL scheme should be"),
        # issue 17 item 13: `sard check` accepted each of these
        ({"camera": {"width": 640, "ppx": 10000}}, "camera: ppx 10000 lies outside the 640"),
        ({"camera": {"distortion": [1e308]}}, "camera.distortion: distortion coefficients"),
        ({"camera": {"fourcc": "MJP\u00e9"}}, "camera.fourcc: fourcc must be four printable"),
        ({"telemetry": {"connect": "udpin://127.0.0.1:99999"}}, "telemetry.connect: udpin://"),
        ({"telemetry": {"connect": "udpout://127.0.0.1"}}, "telemetry.connect: udpout://"),
    ],
)
def test_each_mistake_has_a_dotted_reason(data: dict[str, object], expected: str) -> None:
    errors = errors_of(data)
    assert any(e.startswith(expected) for e in errors), errors


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_fps_accepted_exactly_when_finite_and_in_bounds(fps: float) -> None:
    valid = math.isfinite(fps) and 0 < fps <= 1000
    if valid:
        assert parse_config({"camera": {"fps": fps}}).camera.fps == fps
    else:
        assert errors_of({"camera": {"fps": fps}})[0].startswith("camera.fps: ")


def test_file_problems_are_one_line_reasons(tmp_path: Path) -> None:
    cases = {
        "missing.toml": (None, "no such file"),
        "latin1.toml": (b'[camera]\nsource = "caf\xe9"\n', "not UTF-8 text"),
        "big.toml": (b"#" * (10 * 1024 * 1024), "file too large (10.5 MB > 1.0 MB limit)"),
        "syntax.toml": (b"[camera\nfps = 3\n", "invalid TOML"),
    }
    for name, (content, reason) in cases.items():
        path = tmp_path / name
        if content is not None:
            path.write_bytes(content)
        with pytest.raises(ConfigError) as info:
            load_config(path)
        assert info.value.errors[0].startswith(reason), (name, info.value.errors)
        assert "\n" not in str(info.value)
    with pytest.raises(ConfigError, match="is a directory"):
        load_config(tmp_path)


def test_secret_from_env_or_credentials_dir(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("SARD_WEBHOOK_SECRET", raising=False)
    monkeypatch.delenv("CREDENTIALS_DIRECTORY", raising=False)
    assert read_secret("webhook_secret") is None
    (tmp_path / "webhook_secret").write_text("whsec_fromfile\n", encoding="utf-8")
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(tmp_path))
    secret = read_secret("webhook_secret")
    assert secret is not None
    assert secret.get_secret_value() == "whsec_fromfile"
    assert "whsec" not in repr(secret) and "whsec" not in str(secret)
    monkeypatch.setenv("SARD_WEBHOOK_SECRET", "whsec_env")
    env_secret = read_secret("webhook_secret")
    assert env_secret is not None and env_secret.get_secret_value() == "whsec_env"


def test_example_config_is_current_and_valid() -> None:
    path = REPO / "docs" / "sard.example.toml"
    assert path.read_text(encoding="utf-8") == example_toml(), (
        "docs/sard.example.toml is stale: run `python -m sard.config.docs`"
    )
    assert load_config(path) == SardConfig()


def test_config_reference_is_current() -> None:
    assert (REPO / "docs" / "config.md").read_text(encoding="utf-8") == config_markdown(), (
        "docs/config.md is stale: run `python -m sard.config.docs`"
    )


def test_every_field_is_described() -> None:
    for name, info in SardConfig.model_fields.items():
        section = info.annotation
        assert isinstance(section, type)
        for key, field in section.model_fields.items():
            assert field.description, f"{name}.{key} has no description"


@pytest.mark.parametrize(
    "url", ["serial:///dev/ttyAMA0", "serial://:921600", "serial:///dev/ttyS0:fast"]
)
def test_a_serial_link_needs_device_and_baud(url: str) -> None:
    with pytest.raises(ConfigError, match=r"expected serial:///dev/DEVICE:BAUD"):
        parse_config({"telemetry": {"connect": url}})
