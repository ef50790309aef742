"""Model resolution order, the store, and installs (copy, and download from a local server)."""

from __future__ import annotations

import asyncio
import hashlib
import json
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from aiohttp import web

import sard.detect.store as store_module
from sard.cli.main import main
from sard.detect.store import (
    BUNDLED_MODELS,
    DEFAULT_MODEL,
    download,
    install_file,
    resolve_model,
    store_dir,
)
from sard.detect.synthetic import constant_head_model, tiny_manifest
from sard.errors import ModelError

RGB_MODEL = BUNDLED_MODELS["rgb"]
ROWS = [[32, 32, 16, 16, 0.9, 0.8, 0.1]]

PAYLOAD = bytes(range(256)) * 4096  # 1 MiB
SHA = hashlib.sha256(PAYLOAD).hexdigest()


@pytest.fixture
def clean_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    for var in ("SARD_MODEL", "STATE_DIRECTORY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    # an installed wheel: no models/ folder beside the package (tests/test_detect_bundled.py
    # covers a checkout, whose own models come before the store)
    monkeypatch.setattr(store_module, "BUNDLED_MODELS", {})
    monkeypatch.setattr(store_module, "NAMED_MODELS", ())
    return tmp_path


def test_store_dir_prefers_state_directory(
    clean_env: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert store_dir() == clean_env / "xdg" / "sard" / "models"
    monkeypatch.setenv("STATE_DIRECTORY", f"{clean_env}/state:/other")
    assert store_dir() == clean_env / "state" / "models"


def test_resolution_order(clean_env: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    store = store_dir()
    store.mkdir(parents=True)
    (store / DEFAULT_MODEL).write_bytes(b"x")
    env_model = clean_env / "env.onnx"
    env_model.write_bytes(b"x")
    configured = clean_env / "cfg.onnx"
    configured.write_bytes(b"x")
    assert resolve_model(None) == store / DEFAULT_MODEL
    monkeypatch.setenv("SARD_MODEL", str(env_model))
    assert resolve_model(None) == env_model
    assert resolve_model(str(configured)) == configured
    (store / "named.onnx").write_bytes(b"x")
    assert resolve_model("named.onnx") == store / "named.onnx"


def test_missing_model_names_what_to_download_and_where(clean_env: Path) -> None:
    with pytest.raises(ModelError) as info:
        resolve_model(None)
    text = str(info.value)
    assert DEFAULT_MODEL in text and str(store_dir()) in text and "SARD_MODEL" in text
    assert "\n" not in text


def test_missing_env_model_is_an_error(clean_env: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SARD_MODEL", str(clean_env / "gone.onnx"))
    with pytest.raises(ModelError, match=r"gone\.onnx not found"):
        resolve_model(None)


def test_install_file_verifies_hash(clean_env: Path) -> None:
    src = clean_env / "m.onnx"
    src.write_bytes(PAYLOAD)
    (clean_env / "m.json").write_text("{}")
    target = install_file(src, SHA)
    assert target.read_bytes() == PAYLOAD and (target.parent / "m.json").is_file()
    with pytest.raises(ModelError, match="does not match"):
        install_file(src, "0" * 64, clean_env / "other")
    assert not (clean_env / "other" / "m.onnx").exists()


def test_cli_install_wrong_hash_exits_2(
    clean_env: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = clean_env / "m.onnx"
    src.write_bytes(PAYLOAD)
    assert main(["model", "install", str(src), "--sha256", "1" * 64]) == 2
    assert "does not match" in capsys.readouterr().err
    assert main(["model", "install", str(src), "--sha256", SHA, "--json"]) == 0
    assert (store_dir() / "m.onnx").is_file()


class Server:
    def __init__(self) -> None:
        self.ranges: list[str | None] = []
        self.url = ""


@pytest.fixture
async def server(tmp_path: Path) -> AsyncIterator[Server]:
    served = tmp_path / "served"
    served.mkdir()
    (served / "model.onnx").write_bytes(PAYLOAD)
    state = Server()

    async def handler(request: web.Request) -> web.StreamResponse:
        state.ranges.append(request.headers.get("Range"))
        name = request.match_info["name"]
        if not (served / name).is_file():
            raise web.HTTPNotFound()
        return web.FileResponse(served / name)  # answers Range with 206

    app = web.Application()
    app.router.add_get("/{name}", handler)
    runner = web.AppRunner(app)
    await runner.setup()
    site = web.TCPSite(runner, "127.0.0.1", 0)
    await site.start()
    port = site._server.sockets[0].getsockname()[1]  # type: ignore[union-attr]
    state.url = f"http://127.0.0.1:{port}"
    yield state
    await runner.cleanup()
    # FileResponse reads through the loop's default executor: join its thread.
    await asyncio.get_running_loop().shutdown_default_executor()


async def test_download_verifies_and_installs(server: Server, tmp_path: Path) -> None:
    target = await download(f"{server.url}/model.onnx", SHA, tmp_path / "store", progress=False)
    assert target.read_bytes() == PAYLOAD
    assert server.ranges == [None]


async def test_download_resumes_a_partial_file(server: Server, tmp_path: Path) -> None:
    store = tmp_path / "store"
    store.mkdir()
    (store / "model.onnx.part").write_bytes(PAYLOAD[:300_000])
    target = await download(f"{server.url}/model.onnx", SHA, store, progress=False)
    assert server.ranges == ["bytes=300000-"]
    assert target.read_bytes() == PAYLOAD
    assert not (store / "model.onnx.part").exists()


async def test_download_with_wrong_hash_is_refused(server: Server, tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="does not match"):
        await download(f"{server.url}/model.onnx", "f" * 64, tmp_path, progress=False)
    assert not (tmp_path / "model.onnx").exists()
    assert not (tmp_path / "model.onnx.part").exists()


async def test_download_http_error(server: Server, tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="HTTP 404"):
        await download(f"{server.url}/missing.onnx", SHA, tmp_path, progress=False)


@pytest.mark.parametrize("tail", ["a/..", "a/.", "", ".hidden.onnx", "model.txt", "a/%2e%2e"])
def test_a_url_that_names_no_model_file_is_refused_before_anything_is_written(
    tail: str, clean_env: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 17 item 13: `sard model install http://…/a/..` was an internal error and left a
    stray `.part` in the store."""
    store = clean_env / "store"
    code = main(["model", "install", f"http://127.0.0.1:9/{tail}", "--sha256", SHA,
                 "--dest", str(store), "--no-progress"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "names no model file" in err and len(err.strip().splitlines()) == 1
    assert not store.exists() or not list(store.iterdir())


def test_a_store_name_resolves_with_or_without_onnx_and_a_path_is_no_such_file(
    clean_env: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 16: `--model yolox_nano_coco_dyn` (a store name without `.onnx`) and
    `--model /nonexistent.onnx` both said "download YOLOX…"."""
    store = store_dir()
    store.mkdir(parents=True)
    model = constant_head_model(store / "yolox_nano_coco_dyn.onnx", ROWS, manifest=tiny_manifest())
    assert resolve_model("yolox_nano_coco_dyn") == model
    assert resolve_model("yolox_nano_coco_dyn.onnx") == model
    absent = clean_env / "nonexistent.onnx"
    with pytest.raises(ModelError) as info:
        resolve_model(str(absent))
    assert str(info.value) == f"no such file: {absent}"
    with pytest.raises(ModelError) as info:
        resolve_model("other")
    said = str(info.value)
    assert "download" not in said and "yolox_nano_coco_dyn.onnx" in said and str(store) in said
    # the CLI, the way `detect.model` resolves: a store name runs, a path that is not there
    assert main(["model", "inspect", "yolox_nano_coco_dyn", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["path"] == str(model)
    assert main(["detect", "x.png", "--model", str(absent)]) == 2
    assert capsys.readouterr().err.strip() == f"sard: error: no such file: {absent}"


def test_model_list_shows_store_and_project_models_and_the_default(
    clean_env: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 16: there was no way to see which models a machine has and which one runs."""
    store = store_dir()
    store.mkdir(parents=True)
    constant_head_model(store / "tiny.onnx", ROWS, manifest=tiny_manifest(licence="MIT"))
    (store / "broken.onnx").write_bytes(b"not onnx")
    monkeypatch.setattr(store_module, "BUNDLED_MODELS", {"rgb": RGB_MODEL})
    assert main(["model", "list", "--json"]) == 0
    rows = {r["name"]: r for r in map(json.loads, capsys.readouterr().out.splitlines())}
    assert set(rows) == {"tiny.onnx", "broken.onnx", RGB_MODEL.name}
    tiny, broken, rgb = rows["tiny.onnx"], rows["broken.onnx"], rows[RGB_MODEL.name]
    want = {"where": "store", "head": "yolov5", "input_size": 64, "licence": "MIT"}
    assert {k: tiny[k] for k in want} == want
    assert tiny["bytes"] == (store / "tiny.onnx").stat().st_size and not tiny["default"]
    assert broken["error"] and broken["head"] is None
    want = {"where": "project", "camera_kind": "rgb", "head": "ultralytics", "input_size": 960}
    assert {k: rgb[k] for k in want} == want
    assert rgb["licence"] == "AGPL-3.0" and rgb["card"].endswith(".md") and rgb["default"]
    config = clean_env / "c.toml"
    config.write_text('[detect]\nmodel = "tiny"\n')
    assert main(["model", "list", "--config", str(config)]) == 0
    out = capsys.readouterr().out.splitlines()
    header = out[0].split()
    assert header[:3] == ["default", "name", "where"] and "licence" in header
    (chosen,) = [line for line in out[2:] if line.startswith("*")]
    assert "tiny.onnx" in chosen and "yolov5" in chosen and "MIT" in chosen
    assert out[-1] == f"default (*): {store / 'tiny.onnx'}"
