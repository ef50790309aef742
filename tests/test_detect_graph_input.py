"""The uint8 NHWC input prepended to the graph (`sard.detect.graph_input`) and the cheaper
resize call (`preprocess.interpolation`): both must change the time, never the numbers."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from data_support import SHARED
from hypothesis import given, settings
from hypothesis import strategies as st
from onnx import TensorProto, helper
from onnx_support import session

from sard.detect import graph_input
from sard.detect.detector import Detector, Settings
from sard.detect.manifest import Manifest, find_manifest, sha256_file
from sard.detect.preprocess import Letterboxer, interpolation
from sard.detect.store import project_models
from sard.detect.synthetic import constant_head_model, tiny_manifest
from sard.errors import ModelError
from sitl.demo import scenario_path
from sitl.scene import SceneRenderer, load_scene


def _real_models() -> list[Path]:
    """The project's models, and ../shared's COCO ones where that folder is beside us."""
    coco = [SHARED / "models" / n for n in ("yolox_nano_coco_dyn.onnx", "yolo11n_coco_dyn.onnx")]
    return [p for p in (*project_models(), *coco) if p.is_file()]


@pytest.mark.parametrize("path", _real_models(), ids=lambda p: p.name)
def test_adapted_graph_gives_the_float_graphs_output(path: Path) -> None:
    """Each real model (YOLOX: BGR raw; the YOLO11n ones: RGB /255): the same
    frame as the Python float blob into the file, and as uint8 into the adapted graph."""
    model = onnx.load(str(path))
    man, _ = find_manifest(path, {p.key: p.value for p in model.metadata_props},
                           sha256_file(path), None)  # fmt: skip
    assert graph_input.adapt(model, man, man.input_name) is None
    frame = np.random.default_rng(1).integers(0, 256, (300, 500, 3), dtype=np.uint8)
    as_float = Letterboxer(man, 320, 192)(frame)[0]
    as_uint8 = Letterboxer(man, 320, 192, uint8=True)(frame)[0]
    assert as_uint8.shape == (1, 192, 320, 3) and as_uint8.dtype == np.uint8
    plain, adapted = session(str(path)), session(model)
    name = plain.get_inputs()[0].name
    assert adapted.get_inputs()[0].name == name  # the input keeps its name
    want = plain.run(None, {name: as_float})[0]
    got = adapted.run(None, {name: as_uint8})[0]
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-3 * float(np.abs(want).max()))


@settings(max_examples=60, deadline=None)
@given(
    w=st.integers(8, 400), h=st.integers(8, 400),
    in_w=st.sampled_from([32, 64, 96]), in_h=st.sampled_from([32, 64]),
    rgb=st.booleans(), div255=st.booleans(), centred=st.booleans(), seed=st.integers(0, 99),
)  # fmt: skip
def test_uint8_letterbox_is_the_float_one_before_the_graphs_conversion(  # noqa: PLR0917
    w: int, h: int, in_w: int, in_h: int, rgb: bool, div255: bool, centred: bool, seed: int
) -> None:
    """Whatever the frame and alignment: the uint8 buffer, converted as the prepended nodes
    convert it (BGR→RGB, /255, NHWC→NCHW), is bit for bit the float blob."""
    man = Manifest(head="yolox", channel_order="rgb" if rgb else "bgr",
                   scale="div255" if div255 else "raw",
                   letterbox="center" if centred else "top-left", pad_value=seed)  # fmt: skip
    frame = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    f_blob, f_geom = Letterboxer(man, in_w, in_h)(frame)
    u_blob, u_geom = Letterboxer(man, in_w, in_h, uint8=True)(frame)
    assert f_geom == u_geom
    planes = u_blob.astype(np.float32)
    if div255:
        planes *= np.float32(1 / 255)
    planes = planes.transpose(0, 3, 1, 2)
    if rgb:
        planes = planes[:, ::-1]
    np.testing.assert_array_equal(planes, f_blob)


def test_uint8_letterbox_reuses_its_buffer_and_repads_on_a_new_geometry() -> None:
    man = Manifest(head="yolox", letterbox="center", pad_value=7)
    lb = Letterboxer(man, 64, 64, uint8=True)
    first, _ = lb(np.full((32, 64, 3), 200, np.uint8))  # 16 px pad above and below
    assert first[0, 0, 0].tolist() == [7, 7, 7] and first[0, 20, 10].tolist() == [200] * 3
    second, _ = lb(np.full((64, 32, 3), 100, np.uint8))  # pad left and right: strided area
    assert second is first
    assert second[0, 0, 0].tolist() == [7, 7, 7] and second[0, 0, 20].tolist() == [100] * 3
    assert second[0, 20, 10].tolist() == [7] * 3  # the old content there is pad again


@settings(max_examples=40, deadline=None)
@given(
    w=st.integers(1, 90), h=st.integers(1, 60),
    kx=st.sampled_from([1, 3, 5, 7]), ky=st.sampled_from([1, 3, 5, 7]), seed=st.integers(0, 9),
)  # fmt: skip
def test_odd_integer_shrink_takes_the_exact_shortcut_with_identical_pixels(
    w: int, h: int, kx: int, ky: int, seed: int
) -> None:
    src = np.random.default_rng(seed).integers(0, 256, (h * ky, w * kx, 3), dtype=np.uint8)
    assert interpolation(w * kx, h * ky, w, h) == cv2.INTER_NEAREST_EXACT
    bilinear = cv2.resize(src, (w, h), interpolation=cv2.INTER_LINEAR)
    np.testing.assert_array_equal(cv2.resize(src, (w, h), interpolation=cv2.INTER_NEAREST_EXACT),
                                  bilinear)  # fmt: skip


@pytest.mark.parametrize(
    ("src", "dst"),
    [((1280, 720), (640, 360)), ((1920, 1080), (960, 540)), ((1000, 600), (640, 384))],
)
def test_other_sizes_keep_bilinear(src: tuple[int, int], dst: tuple[int, int]) -> None:
    assert interpolation(*src, *dst) == cv2.INTER_LINEAR


def _graph(
    elem: int, shape: list[int | str], *, subgraph: bool = False, passthrough: bool = False
) -> onnx.ModelProto:
    x = helper.make_tensor_value_info("images", elem, shape)
    y = helper.make_tensor_value_info("out", elem, None)
    if passthrough:  # the input is itself an output
        return helper.make_model(helper.make_graph([], "g", [x], [x]))
    nodes = [helper.make_node("Identity", ["images"], ["out"])]
    if subgraph:
        branch = helper.make_graph([helper.make_node("Identity", ["images"], ["b"])], "b", [],
                                   [helper.make_tensor_value_info("b", elem, None)])  # fmt: skip
        cond = helper.make_tensor_value_info("c", TensorProto.BOOL, [])
        nodes = [helper.make_node("If", ["c"], ["out"], then_branch=branch, else_branch=branch)]
        return helper.make_model(helper.make_graph(nodes, "g", [x, cond], [y]))
    return helper.make_model(helper.make_graph(nodes, "g", [x], [y]))


@pytest.mark.parametrize(
    ("model", "reason"),
    [
        (_graph(TensorProto.UINT8, [1, 3, 64, 64]), "not float32"),
        (_graph(TensorProto.FLOAT, [1, 64, 64, 3]), "not [N, 3, H, W]"),
        (_graph(TensorProto.FLOAT, [1, 3, 64]), "not [N, 3, H, W]"),
        (_graph(TensorProto.FLOAT, [1, 3, 64, 64], passthrough=True), "also a graph output"),
        (_graph(TensorProto.FLOAT, [1, 3, 64, 64], subgraph=True), "subgraphs"),
    ],
)
def test_models_that_cannot_take_uint8_are_left_alone(model: onnx.ModelProto, reason: str) -> None:
    before = model.SerializeToString()
    got = graph_input.adapt(model, Manifest(head="yolov5"), None)
    assert got is not None and reason in got
    assert model.SerializeToString() == before


def test_detector_adapts_and_falls_back_with_the_same_detections(tmp_path: Path) -> None:
    """The synthetic YOLOv5 graph: adapted when asked, float by default; same boxes."""
    rows = [[32, 32, 16, 16, 0.9, 0.8, 0.1]]
    path = constant_head_model(tmp_path / "v5.onnx", rows, manifest=tiny_manifest())
    frame = np.zeros((64, 128, 3), np.uint8)
    adapted = Detector.load(path, settings=Settings(tiling="off", rect=False, uint8_input=True))
    plain = Detector.load(path, settings=Settings(tiling="off", rect=False))
    assert adapted.uint8_input and not plain.uint8_input
    assert adapted.blank().dtype == np.uint8 and plain.blank().dtype == np.float32
    a, b = adapted.detect(frame), plain.detect(frame)
    assert len(a.detections) == len(b.detections) == 1
    assert a.detections[0].box == pytest.approx(b.detections[0].box)
    assert a.detections[0].box == pytest.approx((48.0, 16.0, 80.0, 48.0))


@pytest.mark.parametrize("path", _real_models(), ids=lambda p: p.name)
def test_real_detector_finds_the_same_people_either_way(path: Path) -> None:
    """The demo scene at 15 m, tiled, at a low threshold so that there is plenty to compare."""
    renderer = SceneRenderer(load_scene(scenario_path("demo")), width=640, height=360)
    frame = renderer.render(10.0).image
    adapted = Detector.load(path, settings=Settings(tiling="2x2", conf=0.05, uint8_input=True))
    assert adapted.uint8_input
    a = adapted.detect(frame)
    b = Detector.load(path, settings=Settings(tiling="2x2", conf=0.05, uint8_input=False))
    want = b.detect(frame).detections
    assert want  # the person at least
    assert len(a.detections) == len(want)
    for d, e in zip(a.detections, want, strict=True):
        assert d.box == pytest.approx(e.box, abs=0.05) and d.score == pytest.approx(
            e.score, abs=1e-3
        )


def test_truncated_model_is_refused_the_same_way_with_uint8_input(tmp_path: Path) -> None:
    path = constant_head_model(tmp_path / "v5.onnx", [[32, 32, 16, 16, 0.9, 0.8, 0.1]])
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ModelError, match="cannot load"):
        Detector.load(path, settings=Settings(uint8_input=True))
