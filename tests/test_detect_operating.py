"""Issue 21: the operating point belongs to the model. A flag wins over the user's `[detect]`,
which wins over the manifest's `operating_point`, which wins over the built-in default; `sard
eval` with no options measures the manifest's point; ``auto`` tiling without an altitude says
so instead of silently running one pass."""

from __future__ import annotations

import argparse
import asyncio
import json
import shutil
import tomllib
from pathlib import Path
from typing import Any

import pytest
from data_support import REPO, rendered_dataset
from hypothesis import given, settings
from hypothesis import strategies as st
from model_support import bundled_model
from pydantic import ValidationError
from structlog.testing import capture_logs

from sard.cli.detect import cli_keys, detect_config
from sard.cli.main import main
from sard.config import parse_config
from sard.config.detect import POINT_KEYS, DetectConfig
from sard.detect.manifest import Manifest, OperatingPoint, read_manifest_file
from sard.detect.operating import given_sources, resolve
from sard.service.pipeline import FrameOutcome
from sard.service.wiring import build_service
from sard.track import preload_solver
from sitl.autopilot import free_udp_port

DEFAULT = DetectConfig()

VALUES: dict[str, st.SearchStrategy[Any]] = {
    "conf": st.floats(0.01, 1.0),
    "tiling": st.sampled_from(["off", "auto", "2x3", "1x2", "4x4"]),
    "tile_merge": st.sampled_from(["nms", "nmm"]),
    "merge_threshold": st.floats(0.01, 1.0),
    "min_person_px": st.floats(1.0, 1024.0),
}
"""Each operating-point key (`OperatingPoint`) with values every layer accepts."""


def _layer() -> st.SearchStrategy[dict[str, Any]]:
    return st.fixed_dictionaries({}, optional=VALUES)


def test_every_operating_point_key_is_a_detect_key_and_reported() -> None:
    assert set(VALUES) == set(OperatingPoint.model_fields) <= set(DetectConfig.model_fields)
    assert ("input_size", *VALUES) == POINT_KEYS  # reported in this order


def test_the_example_config_leaves_the_model_its_point() -> None:
    """A copy of docs/sard.example.toml set every key: no manifest could have filled one."""
    example = tomllib.loads((REPO / "docs" / "sard.example.toml").read_text(encoding="utf-8"))
    assert parse_config(example).detect.model_fields_set.isdisjoint(POINT_KEYS)


@settings(max_examples=200, deadline=None)
@given(cli=_layer(), config=_layer(), point=_layer())
def test_precedence_flag_then_config_then_manifest_then_default(
    cli: dict[str, Any], config: dict[str, Any], point: dict[str, Any]
) -> None:
    cfg = DetectConfig.model_validate({**config, **cli})  # what `detect_config` builds
    manifest = Manifest(head="ultralytics", input_size=640, operating_point=point)
    filled, inforce = resolve(dict(cfg), manifest, given_sources(cfg, cli=set(cli)), 640)
    for key in VALUES:
        value = {**cfg.model_dump(), **filled}[key]
        if key in cli:
            expected, source = cli[key], "cli"
        elif key in config:
            expected, source = config[key], "config"
        elif key in point:
            expected, source = point[key], "manifest"
        else:
            expected, source = getattr(DEFAULT, key), "default"
        assert value == inforce.values[key] == expected, key
        assert inforce.sources[key] == source, key
    assert (inforce.values["input_size"], inforce.sources["input_size"]) == (640, "manifest")


@pytest.mark.parametrize(
    ("key", "bad"),
    [("conf", 0.0), ("conf", 1.5), ("tiling", "3"), ("tiling", "0x2"), ("tile_merge", "wbf"),
     ("merge_threshold", 0.0), ("min_person_px", 2000.0), ("min_person_px", float("nan")),
     ("altitude", 50.0)],
)  # fmt: skip
def test_a_manifest_operating_point_is_bounded_as_the_config(key: str, bad: Any) -> None:
    with pytest.raises(ValidationError):
        OperatingPoint.model_validate({key: bad})
    if key in DetectConfig.model_fields:
        with pytest.raises(ValidationError):
            DetectConfig.model_validate({key: bad})


def test_the_command_line_keeps_unset_keys_unset(tmp_path: Path) -> None:
    """`detect_config` once rebuilt `[detect]` from a full dump: every key looked user-set and
    no manifest could fill any."""
    toml = tmp_path / "sard.toml"
    toml.write_text("[detect]\nconf = 0.3\n")
    args = argparse.Namespace(config=str(toml), tiling="1x2", conf=None, model=None)
    cfg = detect_config(args)
    assert cfg.model_fields_set == {"conf", "tiling"} and cli_keys(args) == {"tiling"}
    assert given_sources(cfg, cli_keys(args)) == {"conf": "config", "tiling": "cli"}


def test_the_committed_models_carry_the_point_they_run_at() -> None:
    """Moved, not changed: what `[detect]`'s defaults ran them at (docs/models.md)."""
    for kind in ("rgb", "thermal"):
        path = bundled_model(kind)
        point = read_manifest_file(path.with_suffix(".json")).operating_point
        assert point.model_dump() == {key: getattr(DEFAULT, key) for key in VALUES}


def test_model_inspect_shows_the_point(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["model", "inspect", str(bundled_model("thermal"))]) == 0
    assert (
        "operating point: conf 0.25  tiling auto  tile_merge nmm  merge_threshold 0.5  "
        "min_person_px 32.0\n"
    ) in capsys.readouterr().out


def _with_point(tmp_path: Path, **point: Any) -> Path:
    """A copy of the project's RGB model whose sidecar manifest carries ``point``."""
    src = bundled_model("rgb")
    model = tmp_path / "tuned.onnx"
    shutil.copyfile(src, model)
    manifest = json.loads(src.with_suffix(".json").read_text())
    model.with_suffix(".json").write_text(json.dumps({**manifest, "operating_point": point}))
    return model


@pytest.fixture(scope="module")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return rendered_dataset(tmp_path_factory.mktemp("labelled") / "orbit", frames=4)


def _eval(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[dict[str, Any], str]:
    assert main(["eval", *args, "--no-progress", "--json"]) == 0
    out = capsys.readouterr()
    return json.loads(out.out), out.err


def test_eval_with_no_options_measures_the_manifest_point(
    labelled: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    monkeypatch.delenv("SARD_MODEL", raising=False)
    record, err = _eval(capsys, str(labelled))  # the project's model, its own point
    point = record["operating_point"]
    assert {k: v["source"] for k, v in point.items()} == dict.fromkeys(POINT_KEYS, "manifest")
    assert (record["size"], record["conf"], record["tiling"]) == (960, 0.25, "auto")
    assert "yolo11n-wise-rgb.onnx: tiling auto (manifest) without --alt and --hfov: one " in err

    monkeypatch.setenv("SARD_MODEL", str(_with_point(tmp_path, conf=0.5, tiling="1x2")))
    tuned, err = _eval(capsys, str(labelled))
    assert (tuned["conf"], tuned["tiling"]) == (0.5, "1x2") and "warning" not in err
    assert tuned["operating_point"]["conf"] == {"value": 0.5, "source": "manifest"}
    assert tuned["operating_point"]["tile_merge"] == {"value": "nmm", "source": "default"}
    asked, _ = _eval(capsys, str(labelled), "--model", str(bundled_model("rgb")), "--conf",
                     "0.5", "--tiling", "1x2")  # fmt: skip
    for key in ("detections", "precision", "recall", "map50", "map50_95"):
        assert tuned[key] == asked[key], key  # the same measurement as the flags give


def test_detect_names_the_point_and_where_each_value_came_from(
    labelled: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = _with_point(tmp_path, conf=0.5, tiling="1x2", tile_merge="nms")
    toml = tmp_path / "sard.toml"
    toml.write_text('[detect]\nconf = 0.3\ntile_merge = "nmm"\n')
    image = str(labelled / "images/orbit_00.png")
    common = ["detect", image, "--model", str(model), "--config", str(toml)]
    assert main([*common, "--conf", "0.4", "--json"]) == 0
    first = json.loads(capsys.readouterr().out.splitlines()[0])["model"]["operating_point"]
    assert first["conf"] == {"value": 0.4, "source": "cli"}
    assert first["tile_merge"] == {"value": "nmm", "source": "config"}
    assert first["tiling"] == {"value": "1x2", "source": "manifest"}
    assert first["min_person_px"] == {"value": 32.0, "source": "default"}
    assert main(common) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1] == (
        "operating point: input_size 960 (manifest), conf 0.3 (config), tiling 1x2 (manifest), "
        "tile_merge nmm (config), merge_threshold 0.5 (default), min_person_px 32 (default)"
    )
    assert "2 pass(es)" not in lines[2] and "3 pass(es)" in lines[2]  # 1x2 + the full frame


@pytest.mark.parametrize("where", ["cli", "config"])
def test_auto_tiling_asked_for_without_altitude_is_refused(
    where: str, labelled: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    toml = tmp_path / "sard.toml"
    toml.write_text('[detect]\ntiling = "auto"\n' if where == "config" else "")
    image = str(labelled / "images/orbit_00.png")
    flags = ["--tiling", "auto"] if where == "cli" else []
    for command in (["detect", image], ["eval", str(labelled)]):
        assert main([*command, "--config", str(toml), *flags, "--alt", "40"]) == 2
        err = capsys.readouterr().err
        named = "--tiling auto" if where == "cli" else 'detect.tiling = "auto"'
        assert err == (
            f"sard: error: {named} needs the altitude and field of view (--alt M --hfov DEG) to "
            "plan tiles; pass them, or --tiling off or RxC such as 2x3\n"
        )
    assert main(["detect", image, *flags, "--config", str(toml), "--alt", "40", "--hfov",
                 "76"]) == 0  # fmt: skip
    assert "warning" not in capsys.readouterr().err


async def test_the_daemon_flies_the_manifest_point_and_warns_once_without_altitude(
    tmp_path: Path,
) -> None:
    """No autopilot: no pose, no altitude; ``auto`` tiling runs one pass and says so, once. The
    threshold a ground station's ``SARD_THRESH`` starts from is the model's, not `[detect]`'s
    default (it once overrode the detector's own on every frame)."""
    frames = rendered_dataset(tmp_path / "orbit", frames=2) / "images"
    cfg = parse_config({
        "service": {"state_dir": str(tmp_path / "state")},
        "camera": {"source": str(frames), "fps": 20.0, "loop": True, "width": 640,
                   "height": 360},
        "detect": {"model": str(_with_point(tmp_path, conf=0.4)), "input_size": 320},
        "telemetry": {"connect": f"udpin://127.0.0.1:{free_udp_port()}"},
        "health": {"port": 0},
    })  # fmt: skip
    # without a link the daemon never gets READY, the moment it loads the tracker's solver off
    # the loop: loaded here, or a contest of tracks imports scipy in the loop (blockbuster)
    await asyncio.to_thread(preload_solver)
    service = build_service(cfg)
    service.outcomes = outcomes = asyncio.Queue[FrameOutcome](64)
    with capture_logs() as logs:
        task = asyncio.create_task(service.run(), name="service under test")
        try:
            for _ in range(4):
                await asyncio.wait_for(outcomes.get(), 30.0)
            assert service.reporter is not None and service.reporter.score_threshold() == 0.4
        finally:
            service.stop()
            await asyncio.wait_for(task, timeout=10)
    warned = [e for e in logs if e["event"] == "detect_auto_tiling_without_altitude"]
    assert len(warned) == 1 and warned[0]["log_level"] == "warning"
    assert service.metrics.value("sard_detect_frames_total", decision="auto-no-gsd") >= 4
    loaded = next(e for e in logs if e["event"] == "detector_loaded")
    assert "conf 0.4 (manifest), tiling auto (default)" in loaded["operating_point"]
    await asyncio.get_running_loop().shutdown_default_executor()
