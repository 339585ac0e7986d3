"""Keypoints backend ``onnx``: our TFLite -> ONNX converter and the BlazePose pipeline.

The converted models are checked against TFLite itself: MediaPipe's InferenceCalculator (its
bundled TFLite interpreter with XNNPACK, as MediaPipe runs the models), driven through a
two-node MediaPipe graph. The pipeline is checked against ``mediapipe.solutions.pose`` on a
real frame (tests/data/video_frame_cam03_f30.png, see tests/data/SOURCES.md).
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from physmotion.errors import InputError
from physmotion.keypoints.detectors.onnx import (
    OnnxPoseDetector,
    fixed_point_source_map,
    warp_perspective_bilinear,
)
from physmotion.keypoints.detectors.person_detection import (
    Detection,
    choose_person,
    ssd_anchor_centres,
)
from physmotion.keypoints.detectors.tflite import (
    DimensionMetadata,
    SparsityParameters,
    TfliteModel,
    TfliteOperator,
    TfliteTensor,
    densify,
)
from physmotion.keypoints.detectors.tflite_to_onnx import (
    BLAZEPOSE_MODELS,
    _Converter,
    bundled_tflite,
    convert_blazepose,
    op_counts,
)

FRAME = Path(__file__).parent / "data" / "video_frame_cam03_f30.png"


@pytest.fixture(scope="session")
def blazepose_onnx(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Both bundled models converted once per session (about 1 s on 2 cores)."""
    start = time.perf_counter()
    paths = convert_blazepose(tmp_path_factory.mktemp("blazepose_onnx"))
    print(f"BlazePose TFLite -> ONNX conversion: {time.perf_counter() - start:.2f} s")
    return paths


@pytest.fixture(scope="module")
def frame() -> np.ndarray:
    bgr = cv2.imread(os.fspath(FRAME))
    assert bgr is not None, FRAME
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _detector(paths: dict[str, Path], **options: object) -> OnnxPoseDetector:
    return OnnxPoseDetector(
        os.fspath(paths["pose_landmark_full.onnx"]),
        os.fspath(paths["pose_detection.onnx"]),
        num_threads=1,
        **options,
    )


# ---------------------------------------------------------------------------------------------
# The converter against TFLite


def _tflite_outputs(
    model: Path, size: int, value_range: tuple[float, float], n_outputs: int, rgb: np.ndarray
) -> list[np.ndarray]:
    """The model's outputs (flattened) from MediaPipe's TFLite inference on ``rgb`` (size x size,
    mapped to ``value_range`` by MediaPipe's ImageToTensorCalculator: an identity warp)."""
    import mediapipe as mp
    import mediapipe.calculators.core.split_vector_calculator_pb2
    import mediapipe.calculators.tensor.image_to_tensor_calculator_pb2
    import mediapipe.calculators.tensor.inference_calculator_pb2
    from google.protobuf import text_format
    from mediapipe.framework import calculator_pb2
    from mediapipe.python import packet_creator, packet_getter
    from mediapipe.python._framework_bindings import calculator_graph, image_frame, resource_util

    resource_util.set_resource_dir(os.path.dirname(os.path.dirname(mp.__file__)))
    relative = Path("mediapipe") / model.relative_to(Path(mp.__file__).parent)
    lo, hi = value_range
    ranges = "".join(f"ranges {{ begin: {i} end: {i + 1} }} " for i in range(n_outputs))
    split_outputs = "".join(f'output_stream: "t{i}" ' for i in range(n_outputs))
    to_floats = "".join(
        f'node {{ calculator: "TensorsToFloatsCalculator" input_stream: "TENSORS:t{i}" '
        f'output_stream: "FLOATS:out{i}" }}\n'
        for i in range(n_outputs)
    )
    text = f"""
        input_stream: "image"
        {"".join(f'output_stream: "out{i}" ' for i in range(n_outputs))}
        node {{
          calculator: "ImageToTensorCalculator" input_stream: "IMAGE:image"
          output_stream: "TENSORS:input"
          options {{ [mediapipe.ImageToTensorCalculatorOptions.ext] {{
            output_tensor_width: {size} output_tensor_height: {size}
            output_tensor_float_range {{ min: {lo} max: {hi} }} }} }}
        }}
        node {{
          calculator: "InferenceCalculatorCpu" input_stream: "TENSORS:input"
          output_stream: "TENSORS:output"
          options {{ [mediapipe.InferenceCalculatorOptions.ext] {{
            model_path: "{relative.as_posix()}" delegate {{ xnnpack {{}} }} }} }}
        }}
        node {{
          calculator: "SplitTensorVectorCalculator" input_stream: "output" {split_outputs}
          options {{ [mediapipe.SplitVectorCalculatorOptions.ext] {{ {ranges} }} }}
        }}
        {to_floats}
    """
    config = text_format.Parse(text, calculator_pb2.CalculatorGraphConfig())
    graph = calculator_graph.CalculatorGraph(graph_config=config)
    outputs: dict[int, np.ndarray] = {}
    for i in range(n_outputs):
        graph.observe_output_stream(
            f"out{i}",
            lambda _, packet, i=i: outputs.__setitem__(
                i, np.array(packet_getter.get_float_list(packet), np.float32)
            ),
        )
    graph.start_run()
    packet = packet_creator.create_image_frame(image_format=image_frame.ImageFormat.SRGB, data=rgb)
    graph.add_packet_to_input_stream("image", packet.at(0))
    graph.close()
    return [outputs[i] for i in range(n_outputs)]


@pytest.mark.parametrize(
    ("onnx_name", "size", "value_range", "loose_outputs"),
    [
        ("pose_detection.onnx", 224, (-1.0, 1.0), ()),
        # Identity_2, the segmentation logits (unused), reach ~1500 on noise; float32 sums in
        # another order leave a few 1e-3 of that at an isolated pixel
        ("pose_landmark_full.onnx", 256, (0.0, 1.0), ("Identity_2",)),
    ],
)
def test_converted_model_matches_tflite(
    blazepose_onnx: dict[str, Path],
    onnx_name: str,
    size: int,
    value_range: tuple[float, float],
    loose_outputs: tuple[str, ...],
) -> None:
    import onnxruntime as ort

    rgb = np.random.default_rng(7).integers(0, 256, (size, size, 3), dtype=np.uint8)
    session = ort.InferenceSession(
        os.fspath(blazepose_onnx[onnx_name]), providers=["CPUExecutionProvider"]
    )
    assert [i.name for i in session.get_inputs()] == ["input_1"]
    lo, hi = value_range
    tensor = rgb.astype(np.float32) * np.float32((hi - lo) / 255.0) + np.float32(lo)
    ours = session.run(None, {"input_1": tensor[None]})
    reference = _tflite_outputs(
        bundled_tflite(BLAZEPOSE_MODELS[onnx_name]), size, value_range, len(ours), rgb
    )
    for meta, got, want in zip(session.get_outputs(), ours, reference, strict=True):
        assert got.size == want.size, meta.name
        scale = float(np.abs(want).max())
        tolerance = (5e-3 if meta.name in loose_outputs else 1e-4) * scale + 1e-6
        assert np.abs(got.ravel() - want).max() <= tolerance, meta.name


def test_converted_models_keep_tflite_interface(blazepose_onnx: dict[str, Path]) -> None:
    detector = onnx.load(os.fspath(blazepose_onnx["pose_detection.onnx"]))
    landmarks = onnx.load(os.fspath(blazepose_onnx["pose_landmark_full.onnx"]))

    def interface(model: onnx.ModelProto) -> list[tuple[str, list[int]]]:
        values = list(model.graph.input) + list(model.graph.output)
        return [(v.name, [d.dim_value for d in v.type.tensor_type.shape.dim]) for v in values]

    assert interface(detector) == [
        ("input_1", [1, 224, 224, 3]),
        ("Identity", [1, 2254, 12]),
        ("Identity_1", [1, 2254, 1]),
    ]
    assert interface(landmarks) == [
        ("input_1", [1, 256, 256, 3]),
        ("Identity", [1, 195]),
        ("Identity_1", [1, 1]),
        ("Identity_2", [1, 256, 256, 1]),
        ("Identity_3", [1, 64, 64, 39]),
        ("Identity_4", [1, 117]),
    ]
    ops = {n.op_type for m in (detector, landmarks) for n in m.graph.node}
    assert "DequantizeLinear" not in ops and all(
        i.data_type == TensorProto.FLOAT
        for m in (detector, landmarks)
        for i in m.graph.initializer
        if len(i.dims) == 4
    )


def test_bundled_models_use_the_ops_we_convert() -> None:
    assert op_counts(bundled_tflite(BLAZEPOSE_MODELS["pose_detection.onnx"])) == {
        "ADD": 15,
        "CONCATENATION": 2,
        "CONV_2D": 45,
        "DENSIFY": 38,
        "DEPTHWISE_CONV_2D": 28,
        "DEPTH_TO_SPACE": 3,
        "DEQUANTIZE": 144,
        "PAD": 8,
        "RESHAPE": 6,
        "RESIZE_BILINEAR": 2,
    }
    assert op_counts(bundled_tflite(BLAZEPOSE_MODELS["pose_landmark_full.onnx"])) == {
        "ADD": 28,
        "CONV_2D": 58,
        "DEPTHWISE_CONV_2D": 38,
        "DEQUANTIZE": 192,
        "LOGISTIC": 1,
        "MAX_POOL_2D": 2,
        "PAD": 5,
        "RESHAPE": 3,
        "RESIZE_BILINEAR": 5,
    }


# ---------------------------------------------------------------------------------------------
# Op converters against numpy


def test_densify_csr_in_column_major_traversal() -> None:
    rng = np.random.default_rng(3)
    dense = rng.normal(size=(5, 7)).astype(np.float16)
    dense[rng.random(dense.shape) < 0.6] = 0
    # traverse columns first (d1), then the rows present in each column (CSR over d0)
    columns = dense.T
    segments = np.concatenate([[0], np.cumsum((columns != 0).sum(axis=1))])
    indices = np.concatenate([np.nonzero(col)[0] for col in columns])
    values = np.concatenate([col[col != 0] for col in columns])
    sparsity = SparsityParameters(
        traversal_order=(1, 0),
        block_map=(),
        dim_metadata=(
            DimensionMetadata(dense=True, dense_size=7),
            DimensionMetadata(dense=False, dense_size=0, segments=segments, indices=indices),
        ),
    )
    out = densify(values, dense.shape, sparsity)
    assert out.dtype == np.float16
    np.testing.assert_array_equal(out, dense)


def test_densify_block_sparse() -> None:
    # a 4 x 6 matrix of 2 x 3 blocks, only blocks (0, 1) and (1, 0) stored, row-major inside
    block_a = np.arange(1, 7, dtype=np.float32).reshape(2, 3)
    block_b = np.arange(7, 13, dtype=np.float32).reshape(2, 3)
    expected = np.zeros((4, 6), np.float32)
    expected[0:2, 3:6] = block_a
    expected[2:4, 0:3] = block_b
    sparsity = SparsityParameters(
        traversal_order=(0, 1, 2, 3),
        block_map=(0, 1),
        dim_metadata=(
            DimensionMetadata(dense=True, dense_size=2),
            DimensionMetadata(
                dense=False, dense_size=0, segments=np.array([0, 1, 2]), indices=np.array([1, 0])
            ),
            DimensionMetadata(dense=True, dense_size=2),
            DimensionMetadata(dense=True, dense_size=3),
        ),
    )
    values = np.concatenate([block_a.ravel(), block_b.ravel()])
    np.testing.assert_array_equal(densify(values, (4, 6), sparsity), expected)


def test_densify_rejects_an_inconsistent_encoding() -> None:
    sparsity = SparsityParameters(
        traversal_order=(0, 1),
        block_map=(),
        dim_metadata=(
            DimensionMetadata(dense=True, dense_size=2),
            DimensionMetadata(
                dense=False, dense_size=0, segments=np.array([0, 1, 2]), indices=np.array([0, 1])
            ),
        ),
    )
    with pytest.raises(ValueError, match="entries"):
        densify(np.ones(3, np.float32), (2, 2), sparsity)


class _Options:
    """Stands in for a flatbuffer options table: ``scalar(slot, fmt, default)``."""

    def __init__(self, **slots: int):
        self.slots = {int(k[1:]): v for k, v in slots.items()}

    def scalar(self, slot: int, fmt: str, default: float | int = 0) -> float | int:
        return self.slots.get(slot, default)


def test_depth_to_space_follows_tflite_channel_order() -> None:
    import onnxruntime as ort

    block, n, h, w, c_out = 2, 1, 3, 4, 5
    tensors = (
        TfliteTensor("x", (n, h, w, block * block * c_out), np.float32, None, None),
        TfliteTensor("y", (n, h * block, w * block, c_out), np.float32, None, None),
    )
    op = TfliteOperator("DEPTH_TO_SPACE", (0,), (1,), _Options(s0=block))
    model = _Converter(TfliteModel(tensors, (op,), (0,), (1,)), "test").convert("d2s")
    onnx.checker.check_model(model)
    x = np.random.default_rng(0).normal(size=tensors[0].shape).astype(np.float32)
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    (got,) = session.run(None, {"x": x})
    # TensorFlow: out[b, h * bs + i, w * bs + j, c] = in[b, h, w, (i * bs + j) * C + c]
    expected = (
        x.reshape(n, h, w, block, block, c_out)
        .transpose(0, 1, 3, 2, 4, 5)
        .reshape(n, h * block, w * block, c_out)
    )
    np.testing.assert_array_equal(got, expected)


def test_unsupported_op_names_the_op() -> None:
    tensors = (
        TfliteTensor("x", (1, 4), np.float32, None, None),
        TfliteTensor("y", (1, 4), np.float32, None, None),
    )
    op = TfliteOperator("builtin 47", (0,), (1,), None)
    with pytest.raises(InputError, match="builtin 47"):
        _Converter(TfliteModel(tensors, (op,), (0,), (1,)), "m.tflite").convert("m")


# ---------------------------------------------------------------------------------------------
# Pipeline pieces


def _classic_warp(src: np.ndarray, matrix: np.ndarray, size: int, replicate: bool) -> np.ndarray:
    """OpenCV <= 4.10's bilinear warp in plain numpy: 1/32-pixel positions, integer weights
    ``(32 - fx)(32 - fy) * 32``... summing to 2**15, rounded."""
    pixel, fraction = fixed_point_source_map(matrix, (size, size))
    sx, sy = pixel[..., 0].astype(np.int64), pixel[..., 1].astype(np.int64)
    fx, fy = (fraction & 31).astype(np.int64), (fraction >> 5).astype(np.int64)
    h, w = src.shape[:2]
    total = np.zeros((size, size, src.shape[2]), np.int64)
    for dy, wy in ((0, 32 - fy), (1, fy)):
        for dx, wx in ((0, 32 - fx), (1, fx)):
            px, py = sx + dx, sy + dy
            value = src[np.clip(py, 0, h - 1), np.clip(px, 0, w - 1)].astype(np.int64)
            if not replicate:
                value *= ((px >= 0) & (px < w) & (py >= 0) & (py < h))[..., None]
            total += value * (wx * wy * 32)[..., None]
    return np.clip((total + (1 << 14)) >> 15, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("replicate", [True, False])
def test_warp_is_opencv_classic_fixed_point(frame: np.ndarray, replicate: bool) -> None:
    box = cv2.boxPoints(((700.0, 300.0), (900.0, 900.0), 37.0))  # reaches past the frame
    corners = np.array([[0, 128], [0, 0], [128, 0], [128, 128]], np.float32)
    matrix = cv2.getPerspectiveTransform(box.astype(np.float32), corners)
    got = warp_perspective_bilinear(frame, matrix, (128, 128), replicate)
    np.testing.assert_array_equal(got, _classic_warp(frame, matrix, 128, replicate))


def test_ssd_anchors() -> None:
    anchors = ssd_anchor_centres()
    assert anchors.shape == (2254, 2)
    np.testing.assert_allclose(anchors[:4], [[0.5 / 28, 0.5 / 28]] * 2 + [[1.5 / 28, 0.5 / 28]] * 2)
    np.testing.assert_allclose(anchors[-1], [6.5 / 7, 6.5 / 7])


def test_choose_person_prefers_large_central_boxes() -> None:
    kp = np.zeros((4, 2))
    small_central = Detection((0.45, 0.45, 0.1, 0.1), kp, 0.99)
    large_central = Detection((0.3, 0.2, 0.4, 0.6), kp, 0.6)
    large_corner = Detection((0.0, 0.0, 0.4, 0.6), kp, 0.9)
    assert choose_person([small_central, large_corner, large_central]) is large_central


# ---------------------------------------------------------------------------------------------
# The whole pipeline against MediaPipe


def _mediapipe_solution_heatmap_kernel() -> int:
    """The heatmap kernel mediapipe.solutions.pose runs with in this process.

    Its graph asks for 7, but the Python API builds the graph from a Python copy of the
    config, which loses the option unless its proto module was imported (the extension is
    then registered): RefineLandmarksFromHeatmapCalculator falls back to its default, 9.
    """
    from google.protobuf import descriptor_pool

    try:
        descriptor_pool.Default().FindExtensionByName(
            "mediapipe.RefineLandmarksFromHeatmapCalculatorOptions.ext"
        )
    except KeyError:
        return 9
    return 7


def _mediapipe(rgb: np.ndarray, pose: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    result = pose.process(rgb)
    h, w = rgb.shape[:2]
    lm = result.pose_landmarks.landmark
    image = np.array([[p.x * w - 0.5, p.y * h - 0.5] for p in lm])
    world = np.array([[p.x, p.y, p.z] for p in result.pose_world_landmarks.landmark])
    return image, np.array([p.visibility for p in lm]), world


def test_agrees_with_mediapipe_static_image_mode(
    blazepose_onnx: dict[str, Path], frame: np.ndarray
) -> None:
    import mediapipe as mp

    kernel = _mediapipe_solution_heatmap_kernel()
    with mp.solutions.pose.Pose(
        static_image_mode=True, model_complexity=1, smooth_landmarks=False
    ) as pose:
        image, visibility, world = _mediapipe(frame, pose)
    with _detector(blazepose_onnx, static_image_mode=True, heatmap_kernel=kernel) as detector:
        ours = detector.process(frame)
    assert ours is not None and ours.image.shape == (33, 2)
    visible = visibility > 0.5
    assert visible.sum() >= 25
    distance = np.linalg.norm(ours.image - image, axis=1)
    assert distance[visible].max() < 0.5  # measured: 0.01 px (docs/pose-models.md)
    assert np.abs(ours.confidence - visibility).max() < 0.02
    assert np.abs(ours.world - world).max() < 2e-3  # metres


def test_tracking_agrees_with_mediapipe_video_mode(
    blazepose_onnx: dict[str, Path], frame: np.ndarray
) -> None:
    """Frame 2 is tracked from frame 1's landmarks (through the auxiliary landmarks' filter),
    frame 3 from frame 2's: the crops move, and both pipelines move them alike."""
    import mediapipe as mp

    kernel = _mediapipe_solution_heatmap_kernel()
    with (
        mp.solutions.pose.Pose(
            static_image_mode=False, model_complexity=1, smooth_landmarks=True
        ) as pose,
        _detector(blazepose_onnx, heatmap_kernel=kernel) as detector,
    ):
        results = [(_mediapipe(frame, pose), detector.process(frame)) for _ in range(3)]
    (first, _, _), _ = results[0]
    (last, visibility, _), last_ours = results[-1]
    assert np.linalg.norm(last - first, axis=1).max() > 5  # the tracked crop changed things
    visible = visibility > 0.5
    assert np.linalg.norm(last_ours.image - last, axis=1)[visible].max() < 0.5
    assert np.abs(last_ours.confidence - visibility).max() < 0.02


@pytest.mark.parametrize("with_detector", [True, False])
def test_no_person_gives_none(blazepose_onnx: dict[str, Path], with_detector: bool) -> None:
    grey = np.full((480, 640, 3), 128, np.uint8)
    detector = OnnxPoseDetector(
        os.fspath(blazepose_onnx["pose_landmark_full.onnx"]),
        os.fspath(blazepose_onnx["pose_detection.onnx"]) if with_detector else None,
        num_threads=1,
    )
    assert detector.process(grey) is None
    assert detector.process(grey) is None  # and again, with nothing to track


def test_make_detector_builds_the_onnx_backend(
    blazepose_onnx: dict[str, Path], frame: np.ndarray
) -> None:
    from physmotion.keypoints.detectors.registry import make_detector
    from physmotion.keypoints.layouts import get_layout

    detector = make_detector(
        "onnx",
        {
            "landmark_model": os.fspath(blazepose_onnx["pose_landmark_full.onnx"]),
            "detector_model": os.fspath(blazepose_onnx["pose_detection.onnx"]),
            "num_threads": 1,
        },
    )
    assert detector.layout == "blazepose33"
    found = detector.process(frame)
    detector.close()
    k = get_layout("blazepose33").num_keypoints
    assert found.image.shape == (k, 2) and found.world.shape == (k, 3)
    assert found.confidence.shape == (k,) and np.all(
        (found.confidence >= 0) & (found.confidence <= 1)
    )
    h, w = frame.shape[:2]
    hips = found.image[[23, 24]]
    assert np.all((hips >= 0) & (hips < [w, h]))
    assert math.isclose(found.world[[23, 24], 1].mean(), 0.0, abs_tol=0.05)  # hip-centred


def test_missing_model_is_an_input_error(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere" / "pose_landmark_full.onnx"
    with pytest.raises(InputError, match="convert_blazepose_onnx"):
        OnnxPoseDetector(os.fspath(missing))


def test_model_outside_the_contract_is_an_input_error(tmp_path: Path) -> None:
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 256, 256])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3, 256, 256])
    graph = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "nchw", [x], [y])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path = tmp_path / "nchw.onnx"
    onnx.save(model, path)
    with pytest.raises(InputError, match=r"nchw\.onnx.*\(1, S, S, 3\)"):
        OnnxPoseDetector(os.fspath(path))
