"""The model store and how a model path is resolved.

Order: the configured value (a path, or a bare name, with or without ``.onnx``, looked up in the
store and then among the project's own models), then
``$SARD_MODEL``, then the project's own model for the camera kind (`BUNDLED_MODELS`, in a
source checkout), then the store itself: ``$STATE_DIRECTORY/models`` under systemd, else
``$XDG_DATA_HOME/sard/models`` (default ``~/.local/share/sard/models``). ``install_model`` copies
a local file or downloads a URL (aiohttp, resumable with ``Range``, tqdm progress on stderr)
into the store and verifies its sha256 before it becomes visible under its final name.
"""

from __future__ import annotations

import asyncio
import functools
import os
import re
import shutil
import sys
from pathlib import Path
from urllib.parse import urlparse

from tqdm import tqdm

from sard.detect.manifest import sha256_file, sidecar_paths
from sard.errors import InputError, ModelError

DEFAULT_MODEL = "yolox_nano_coco_dyn.onnx"
"""The permissive default detector (YOLOX-nano COCO, Apache-2.0)."""

tqdm.monitor_interval = 0  # no monitor thread: a progress bar must not outlive its download


def store_dir() -> Path:
    """Where installed models live (not created here)."""
    state = os.environ.get("STATE_DIRECTORY")
    if state:
        # systemd may pass several colon-separated directories; the first is ours.
        return Path(state.split(":")[0]) / "models"
    data = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(data) / "sard" / "models"


def _missing(what: str) -> ModelError:
    return ModelError(
        f"{what}: download {DEFAULT_MODEL} (YOLOX-nano COCO, Apache-2.0; see docs/detection.md) "
        f"with `sard model install PATH|URL --sha256 H` into {store_dir()}/ "
        "or set SARD_MODEL=/path/to/model.onnx"
    )


_MODELS = Path(__file__).resolve().parents[2] / "models"
BUNDLED_MODELS = {
    "rgb": _MODELS / "rgb/yolo11n-wise-rgb.onnx",
    "thermal": _MODELS / "thermal/yolo11n-hituav-thermal.onnx",
}
"""Models trained by this project and committed with it (a source checkout; see docs/models.md),
the default for their `camera.kind` when nothing else names a model."""

NAMED_MODELS = (_MODELS / "rgb/yolo11n-land-rgb.onnx",)
"""The project's other models: chosen by name (``detect.model = "yolo11n-land-rgb"``), never
by default — a specialist that gives up one domain for another (the land model loses the
sea; docs/models.md, session 15)."""


def project_models() -> tuple[Path, ...]:
    """Every model file the project commits: the defaults, then the named ones."""
    return (*BUNDLED_MODELS.values(), *NAMED_MODELS)


def resolve_model(configured: str | None, kind: str = "rgb") -> Path:
    """The model file to load: config value, then ``$SARD_MODEL``, then the project's own model
    for this camera ``kind`` when the checkout has one, then the store."""
    if configured:
        return _named(configured)
    env = os.environ.get("SARD_MODEL")
    if env:
        path = Path(env).expanduser()
        if path.is_file():
            return path
        raise _missing(f"SARD_MODEL={env} not found")
    store = store_dir()
    bundled = BUNDLED_MODELS.get(kind)
    if bundled is not None and bundled.is_file():
        return bundled
    if (store / DEFAULT_MODEL).is_file():
        return store / DEFAULT_MODEL
    found = store_models()
    if len(found) == 1:
        return found[0]
    if len(found) > 1:
        names = ", ".join(p.name for p in found)
        raise ModelError(f"several models in {store} ({names}): set detect.model or SARD_MODEL")
    raise _missing(f"no detector model in {store}")


def _named(value: str) -> Path:
    """A configured model: a file path, or the name of a store or project model with or without
    its ``.onnx`` (``yolox_nano_coco_dyn``). A path that is not there is "no such file", not a
    prompt to download the default model."""
    path = Path(value).expanduser()
    if path.is_file():
        return path
    if path.name != value:  # a path (it has a folder part): no store name to look up
        raise ModelError(f"no such file: {path}")
    names = (value,) if value.endswith(".onnx") else (value, f"{value}.onnx")
    for known in (*(store_dir() / n for n in names), *project_models()):
        if known.name in names and known.is_file():
            return known
    installed = ", ".join(p.name for p in store_models()) or "none"
    raise ModelError(
        f"model {value}: no such file here, nor in the model store {store_dir()} (installed: "
        f"{installed}; see `sard model list`); install it with "
        "`sard model install PATH|URL --sha256 H`"
    )


def store_models() -> list[Path]:
    """The ``*.onnx`` files in the store, by name (none when it does not exist yet)."""
    store = store_dir()
    return sorted(store.glob("*.onnx")) if store.is_dir() else []


def _verify(path: Path, sha256: str) -> None:
    actual = sha256_file(path)
    if actual != sha256.lower():
        path.unlink(missing_ok=True)
        raise ModelError(
            f"{path.name}: sha256 {actual} does not match the expected {sha256.lower()}: "
            "refused (truncated or wrong file)"
        )


MAX_MODEL_BYTES = 2 * 2**30
"""A download larger than this is not a detector model (ours are 11 MB)."""
_SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*\.onnx")


def _model_name(name: str, source: str) -> str:
    """``name`` if it is a plain ``*.onnx`` file name (no ``..``, no hidden file, no path)."""
    if not _SAFE_NAME.fullmatch(name):
        raise InputError(
            f"{source}: names no model file ({name!r}); expected a plain name ending in .onnx"
        )
    return name


def _target(name: str, dest_dir: Path | None) -> Path:
    directory = dest_dir or store_dir()
    directory.mkdir(parents=True, exist_ok=True)
    return directory / name


def install_file(source: Path, sha256: str, dest_dir: Path | None = None) -> Path:
    """Copy a local model (and its sidecar manifest, if any) into the store after hashing it."""
    if not source.is_file():
        raise InputError(f"{source}: no such model file")
    target = _target(_model_name(source.name, str(source)), dest_dir)
    part = target.with_name(target.name + ".part")
    shutil.copyfile(source, part)
    _verify(part, sha256)
    part.replace(target)
    for side in sidecar_paths(source):
        if side.is_file():
            shutil.copyfile(side, target.with_name(side.name))
    return target


async def download(
    url: str,
    sha256: str,
    dest_dir: Path | None = None,
    *,
    chunk: int = 1 << 16,
    progress: bool = True,
    timeout_s: float = 600.0,
) -> Path:
    """Download ``url`` into the store, resuming a ``.part`` left by an earlier try.

    The server's answer to ``Range`` decides: 206 appends, 200 restarts from zero, 416 means
    the part is already complete. The file gets its final name only after the hash matches.
    """
    import aiohttp  # here: resolving a model (every run) needs no HTTP client

    name = _model_name(Path(urlparse(url).path).name, url)
    # every file operation on a thread: the loop also runs the transfer (and maybe more)
    target, have = await asyncio.to_thread(_resume_point, name, dest_dir)
    part = target.with_name(target.name + ".part")
    headers = {"Range": f"bytes={have}-"} if have else {}
    timeout = aiohttp.ClientTimeout(total=timeout_s, sock_read=60)
    try:
        async with (
            aiohttp.ClientSession(timeout=timeout) as session,
            session.get(url, headers=headers) as resp,
        ):
            if resp.status == 416 and have:
                await asyncio.to_thread(_verify_and_place, part, target, sha256)
                return target
            if resp.status not in (200, 206):
                raise ModelError(f"{url}: HTTP {resp.status} {resp.reason}")
            append = resp.status == 206
            total = (resp.content_length or 0) + (have if append else 0)
            fh = await asyncio.to_thread(part.open, "ab" if append else "wb")
            bar = await asyncio.to_thread(
                functools.partial(
                    tqdm,
                    total=total or None,
                    initial=have if append else 0,
                    unit="B",
                    unit_scale=True,
                    desc=name,
                    file=sys.stderr,
                    disable=not progress,
                )
            )  # (tqdm looks at the terminal and the working directory)
            with fh, bar:
                written = have if append else 0
                async for block in resp.content.iter_chunked(chunk):
                    written += len(block)
                    if written > MAX_MODEL_BYTES:
                        await asyncio.to_thread(part.unlink, missing_ok=True)  # nothing to resume
                        raise ModelError(
                            f"{url}: larger than {MAX_MODEL_BYTES // 2**30} GiB: not a detector "
                            "model; refused"
                        )
                    await asyncio.to_thread(fh.write, block)
                    bar.update(len(block))
    except OSError as err:
        raise ModelError(f"{url}: cannot write {part}: {err.strerror or err}") from err
    except aiohttp.ClientError as err:
        raise ModelError(f"{url}: download failed ({err}); run again to resume") from err
    except TimeoutError as err:
        raise ModelError(f"{url}: download timed out; run again to resume") from err
    await asyncio.to_thread(_verify_and_place, part, target, sha256)
    return target


def _resume_point(name: str, dest_dir: Path | None) -> tuple[Path, int]:
    """The store path of ``name`` (its folder made) and the bytes of a ``.part`` left there."""
    target = _target(name, dest_dir)
    part = target.with_name(target.name + ".part")
    return target, part.stat().st_size if part.exists() else 0


def _verify_and_place(part: Path, target: Path, sha256: str) -> None:
    _verify(part, sha256)
    part.replace(target)
