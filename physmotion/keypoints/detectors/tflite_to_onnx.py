"""Our own TFLite -> ONNX converter, for the two BlazePose models that ship in mediapipe.

Why our own: the bundled ``.tflite`` files store their weights as float16, some of them as
TFLite *sparse* tensors, and the graph expands them at load time with ``DENSIFY`` and
``DEQUANTIZE`` ops, which no ONNX runtime has. We read the flatbuffer ourselves (a small
reader over ``struct``, following the field numbering of TFLite's ``schema.fbs``; no schema
package needed: :mod:`physmotion.keypoints.detectors.tflite`), fold every chain of constant
``DENSIFY`` / ``DEQUANTIZE`` into a float32 initializer, and translate the remaining ops one
by one into standard ONNX ops (opset :data:`OPSET`) with :mod:`onnx.helper`.

Layout: TFLite is NHWC, ONNX's convolutions are NCHW. Every rank-4 activation is held in NCHW
inside the ONNX graph; the model's NHWC input gets one ``Transpose`` after it, rank-4 outputs
one before them, and a ``RESHAPE`` of a rank-4 activation first goes back to NHWC so that its
element order is TFLite's. Inputs and outputs keep their TFLite names, shapes and dtypes.

Ops handled (exactly those of ``pose_detection.tflite`` and ``pose_landmark_full.tflite``):
ADD, CONCATENATION, CONV_2D, DEPTHWISE_CONV_2D, DEPTH_TO_SPACE, DEQUANTIZE (float16
constants), DENSIFY (constants), LOGISTIC, MAX_POOL_2D, PAD, RESHAPE, RESIZE_BILINEAR, with
their fused activations (NONE, RELU, RELU_N1_TO_1, RELU6, TANH). Anything else raises
``InputError`` naming the op, so a new model fails loudly rather than converting wrongly.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from physmotion.errors import InputError
from physmotion.io.atomic import atomic_path
from physmotion.keypoints.detectors.tflite import (
    TfliteModel,
    TfliteOperator,
    densify,
    read_tflite,
)

#: ONNX opset of the converted graphs (onnxruntime >= 1.14 runs it).
OPSET = 17

# --------------------------------------------------------------------------------------------
# ONNX graph building

_NHWC_TO_NCHW = (0, 3, 1, 2)
_NCHW_TO_NHWC = (0, 2, 3, 1)
_ONNX_DTYPES = {
    np.float32: TensorProto.FLOAT,
    np.float16: TensorProto.FLOAT16,
    np.int32: TensorProto.INT32,
    np.int64: TensorProto.INT64,
    np.uint8: TensorProto.UINT8,
    np.int8: TensorProto.INT8,
    np.int16: TensorProto.INT16,
    np.bool_: TensorProto.BOOL,
}


class _Converter:
    """Translates one TfliteModel into ONNX nodes; ``constants`` holds folded tensors."""

    def __init__(self, model: TfliteModel, source: str):
        self.model = model
        self.source = source
        self.nodes: list[onnx.NodeProto] = []
        self.initializers: list[onnx.TensorProto] = []
        self.constants: dict[int, np.ndarray] = {}
        self.nchw: set[int] = set()  # rank-4 activations held as NCHW
        self._counter = 0
        for index, tensor in enumerate(model.tensors):
            if tensor.data is not None and tensor.sparsity is None:
                self.constants[index] = tensor.data.reshape(tensor.shape)

    # -- names and helpers
    def value(self, index: int) -> str:
        return f"t{index}"

    def fresh(self, hint: str) -> str:
        self._counter += 1
        return f"{hint}_{self._counter}"

    def const(self, array: np.ndarray, hint: str) -> str:
        name = self.fresh(hint)
        self.initializers.append(numpy_helper.from_array(np.ascontiguousarray(array), name))
        return name

    def node(self, op_type: str, inputs: list[str], outputs: list[str], **attrs: object) -> None:
        self.nodes.append(
            helper.make_node(op_type, inputs, outputs, name=self.fresh(op_type), **attrs)
        )

    def fail(self, op: TfliteOperator, why: str) -> InputError:
        return InputError(f"{self.source}: cannot convert {op.op}: {why}")

    def constant_input(self, op: TfliteOperator, position: int) -> np.ndarray:
        index = op.inputs[position]
        if index not in self.constants:
            raise self.fail(op, f"input {position} must be a constant")
        return self.constants[index]

    def activation_input(self, op: TfliteOperator, position: int) -> str:
        """The ONNX value of an input; a constant becomes an initializer in the right layout."""
        index = op.inputs[position]
        if index in self.constants:
            return self.const(self.constants[index].astype(np.float32), "const")
        return self.value(index)

    def shape(self, index: int) -> tuple[int, ...]:
        return self.model.tensors[index].shape

    def emit_activation(self, code: int, raw: str, out: str, op: TfliteOperator) -> None:
        """Fused activation ``code`` (schema ActivationFunctionType) from ``raw`` into ``out``."""
        if code == 0:
            self.node("Identity", [raw], [out])
        elif code == 1:
            self.node("Relu", [raw], [out])
        elif code in (2, 3):
            low, high = (-1.0, 1.0) if code == 2 else (0.0, 6.0)
            lo = self.const(np.array(low, np.float32), "clip_min")
            hi = self.const(np.array(high, np.float32), "clip_max")
            self.node("Clip", [raw, lo, hi], [out])
        elif code == 4:
            self.node("Tanh", [raw], [out])
        else:
            raise self.fail(op, f"fused activation {code} is not supported")

    def with_activation(self, op: TfliteOperator, code: int) -> str:
        """Where the op's raw result goes: its output, or a temporary feeding the activation."""
        return self.value(op.outputs[0]) if code == 0 else self.fresh("preact")

    def finish_activation(self, op: TfliteOperator, code: int, raw: str) -> None:
        if code != 0:
            self.emit_activation(code, raw, self.value(op.outputs[0]), op)

    @staticmethod
    def same_padding(size: int, kernel: int, stride: int, dilation: int) -> tuple[int, int]:
        """TFLite SAME padding (the extra pixel, if any, at the end)."""
        out = -(-size // stride)
        effective = (kernel - 1) * dilation + 1
        total = max((out - 1) * stride + effective - size, 0)
        return total // 2, total - total // 2

    def spatial_pads(
        self,
        op: TfliteOperator,
        padding: int,
        in_hw: tuple[int, int],
        kernel: tuple[int, int],
        stride: tuple[int, int],
        dilation: tuple[int, int],
    ) -> list[int]:
        if padding == 1:  # VALID
            return [0, 0, 0, 0]
        if padding != 0:
            raise self.fail(op, f"padding {padding} is not SAME or VALID")
        top, bottom = self.same_padding(in_hw[0], kernel[0], stride[0], dilation[0])
        left, right = self.same_padding(in_hw[1], kernel[1], stride[1], dilation[1])
        return [top, left, bottom, right]

    def require_nchw(self, op: TfliteOperator, position: int) -> str:
        index = op.inputs[position]
        if index not in self.nchw:
            raise self.fail(op, "expects a rank-4 activation input")
        return self.value(index)

    # -- ops
    def op_DENSIFY(self, op: TfliteOperator) -> None:
        tensor = self.model.tensors[op.inputs[0]]
        if tensor.data is None or tensor.sparsity is None:
            raise self.fail(op, "input is not a constant sparse tensor")
        try:
            dense = densify(tensor.data, tensor.shape, tensor.sparsity)
        except ValueError as exc:
            raise self.fail(op, f"{tensor.name}: {exc}") from exc
        self.constants[op.outputs[0]] = dense

    def op_DEQUANTIZE(self, op: TfliteOperator) -> None:
        source = self.constant_input(op, 0)
        if source.dtype != np.float16:
            raise self.fail(op, f"only float16 constants are supported, not {source.dtype}")
        self.constants[op.outputs[0]] = source.astype(np.float32)

    def op_CONV_2D(self, op: TfliteOperator, depthwise: bool = False) -> None:
        opts = op.options
        x = self.require_nchw(op, 0)
        weights = self.constant_input(op, 1).astype(np.float32)
        # Conv2DOptions: padding, stride_w, stride_h, activation, dilation_w, dilation_h;
        # DepthwiseConv2DOptions has depth_multiplier (redundant with the weights) after stride_h
        shift = 1 if depthwise else 0
        padding = int(opts.scalar(0, "b"))
        stride = (int(opts.scalar(2, "i")), int(opts.scalar(1, "i")))
        act = int(opts.scalar(3 + shift, "b"))
        dilation = (int(opts.scalar(5 + shift, "i", 1)), int(opts.scalar(4 + shift, "i", 1)))
        if depthwise:
            # [1, kh, kw, C * multiplier] -> [C * multiplier, 1, kh, kw], one group per channel
            kernel = weights.transpose(3, 0, 1, 2)
            groups = self.shape(op.inputs[0])[3]
        else:
            kernel = weights.transpose(0, 3, 1, 2)  # [O, kh, kw, I] -> [O, I, kh, kw]
            groups = 1
        in_shape = self.shape(op.inputs[0])
        hw = (in_shape[1], in_shape[2])
        pads = self.spatial_pads(op, padding, hw, kernel.shape[2:], stride, dilation)
        inputs = [x, self.const(kernel, "weight")]
        if len(op.inputs) > 2 and op.inputs[2] >= 0:
            inputs.append(self.const(self.constant_input(op, 2).astype(np.float32), "bias"))
        raw = self.with_activation(op, act)
        self.node(
            "Conv",
            inputs,
            [raw],
            kernel_shape=list(kernel.shape[2:]),
            strides=list(stride),
            dilations=list(dilation),
            pads=pads,
            group=int(groups),
        )
        self.finish_activation(op, act, raw)
        self.nchw.add(op.outputs[0])

    def op_DEPTHWISE_CONV_2D(self, op: TfliteOperator) -> None:
        self.op_CONV_2D(op, depthwise=True)

    def _broadcast_operand(self, op: TfliteOperator, position: int, out_rank4: bool) -> str:
        index = op.inputs[position]
        if index in self.constants:
            value = self.constants[index].astype(np.float32)
            if out_rank4 and value.ndim > 0:
                value = value.reshape((1,) * (4 - value.ndim) + value.shape)
                value = value.transpose(_NHWC_TO_NCHW)
            return self.const(value, "operand")
        if out_rank4 and index not in self.nchw:
            raise self.fail(op, "mixes a rank-4 activation with a lower-rank one")
        return self.value(index)

    def op_ADD(self, op: TfliteOperator) -> None:
        act = int(op.options.scalar(0, "b")) if op.options is not None else 0
        rank4 = any(i in self.nchw for i in op.inputs)
        a = self._broadcast_operand(op, 0, rank4)
        b = self._broadcast_operand(op, 1, rank4)
        raw = self.with_activation(op, act)
        self.node("Add", [a, b], [raw])
        self.finish_activation(op, act, raw)
        if rank4:
            self.nchw.add(op.outputs[0])

    def op_CONCATENATION(self, op: TfliteOperator) -> None:
        axis = int(op.options.scalar(0, "i"))
        act = int(op.options.scalar(1, "b"))
        rank = len(self.shape(op.outputs[0]))
        axis = axis % rank
        rank4 = all(i in self.nchw for i in op.inputs)
        if rank == 4 and not rank4:
            raise self.fail(op, "concatenates rank-4 tensors that are not all activations")
        if rank4:
            axis = _NHWC_TO_NCHW.index(axis)
        raw = self.with_activation(op, act)
        self.node("Concat", [self.value(i) for i in op.inputs], [raw], axis=axis)
        self.finish_activation(op, act, raw)
        if rank4:
            self.nchw.add(op.outputs[0])

    def op_DEPTH_TO_SPACE(self, op: TfliteOperator) -> None:
        x = self.require_nchw(op, 0)
        block = int(op.options.scalar(0, "i"))
        # TFLite's depth-to-space takes channel (i * block + j) * C_out + c: ONNX's DCR order
        self.node("DepthToSpace", [x], [self.value(op.outputs[0])], blocksize=block, mode="DCR")
        self.nchw.add(op.outputs[0])

    def op_LOGISTIC(self, op: TfliteOperator) -> None:
        self.node("Sigmoid", [self.value(op.inputs[0])], [self.value(op.outputs[0])])
        if op.inputs[0] in self.nchw:
            self.nchw.add(op.outputs[0])

    def op_MAX_POOL_2D(self, op: TfliteOperator) -> None:
        opts = op.options
        x = self.require_nchw(op, 0)
        padding = int(opts.scalar(0, "b"))
        stride = (int(opts.scalar(2, "i")), int(opts.scalar(1, "i")))
        kernel = (int(opts.scalar(4, "i")), int(opts.scalar(3, "i")))
        act = int(opts.scalar(5, "b"))
        in_shape = self.shape(op.inputs[0])
        pads = self.spatial_pads(op, padding, (in_shape[1], in_shape[2]), kernel, stride, (1, 1))
        raw = self.with_activation(op, act)
        self.node("MaxPool", [x], [raw], kernel_shape=list(kernel), strides=list(stride), pads=pads)
        self.finish_activation(op, act, raw)
        self.nchw.add(op.outputs[0])

    def op_PAD(self, op: TfliteOperator) -> None:
        paddings = self.constant_input(op, 1).astype(np.int64)  # [rank, 2] (before, after)
        index = op.inputs[0]
        if index in self.nchw:
            paddings = paddings[list(_NHWC_TO_NCHW)]
        pads = np.concatenate([paddings[:, 0], paddings[:, 1]])
        self.node("Pad", [self.value(index), self.const(pads, "pads")], [self.value(op.outputs[0])])
        if index in self.nchw:
            self.nchw.add(op.outputs[0])

    def op_RESHAPE(self, op: TfliteOperator) -> None:
        index = op.inputs[0]
        x = self.value(index)
        if index in self.nchw:  # back to TFLite's element order first
            nhwc = self.fresh("nhwc")
            self.node("Transpose", [x], [nhwc], perm=list(_NCHW_TO_NHWC))
            x = nhwc
        out_shape = self.shape(op.outputs[0])
        target = self.const(np.array(out_shape, np.int64), "shape")
        if len(out_shape) == 4:
            reshaped = self.fresh("reshaped")
            self.node("Reshape", [x, target], [reshaped])
            self.node(
                "Transpose", [reshaped], [self.value(op.outputs[0])], perm=list(_NHWC_TO_NCHW)
            )
            self.nchw.add(op.outputs[0])
        else:
            self.node("Reshape", [x, target], [self.value(op.outputs[0])])

    def op_RESIZE_BILINEAR(self, op: TfliteOperator) -> None:
        x = self.require_nchw(op, 0)
        size = self.constant_input(op, 1).astype(np.int64)
        align_corners = bool(op.options.scalar(2, "b")) if op.options is not None else False
        half_pixel = bool(op.options.scalar(3, "b")) if op.options is not None else False
        if align_corners:
            mode = "align_corners"
        elif half_pixel:
            mode = "half_pixel"
        else:
            mode = "asymmetric"
        n, _, _, c = self.shape(op.inputs[0])
        sizes = self.const(np.array([n, c, size[0], size[1]], np.int64), "sizes")
        self.node(
            "Resize",
            [x, "", "", sizes],
            [self.value(op.outputs[0])],
            mode="linear",
            coordinate_transformation_mode=mode,
        )
        self.nchw.add(op.outputs[0])

    # -- the whole graph
    def convert(self, graph_name: str) -> onnx.ModelProto:
        inputs, outputs = [], []
        for index in self.model.inputs:
            tensor = self.model.tensors[index]
            inputs.append(
                helper.make_tensor_value_info(tensor.name, _ONNX_DTYPES[tensor.dtype], tensor.shape)
            )
            if len(tensor.shape) == 4:
                self.node("Transpose", [tensor.name], [self.value(index)], perm=list(_NHWC_TO_NCHW))
                self.nchw.add(index)
            else:
                self.node("Identity", [tensor.name], [self.value(index)])
        for op in self.model.operators:
            handler: Callable[[TfliteOperator], None] | None = getattr(self, f"op_{op.op}", None)
            if handler is None:
                raise InputError(
                    f"{self.source}: TFLite op {op.op} is not supported by "
                    "physmotion.keypoints.detectors.tflite_to_onnx (it converts the BlazePose "
                    "models' ops only)"
                )
            handler(op)
        for index in self.model.outputs:
            tensor = self.model.tensors[index]
            if index in self.nchw:
                self.node("Transpose", [self.value(index)], [tensor.name], perm=list(_NCHW_TO_NHWC))
            else:
                self.node("Identity", [self.value(index)], [tensor.name])
            outputs.append(
                helper.make_tensor_value_info(tensor.name, _ONNX_DTYPES[tensor.dtype], tensor.shape)
            )
        graph = helper.make_graph(self.nodes, graph_name, inputs, outputs, self.initializers)
        model = helper.make_model(
            graph,
            opset_imports=[helper.make_opsetid("", OPSET)],
            producer_name="physmotion.keypoints.detectors.tflite_to_onnx",
        )
        model.ir_version = 8  # readable by onnxruntime >= 1.14
        return model


def convert_tflite(path: str | os.PathLike) -> onnx.ModelProto:
    """The ONNX model equivalent to the TFLite model at ``path`` (not yet checked or saved)."""
    model = read_tflite(path)
    return _Converter(model, os.fspath(path)).convert(Path(path).stem)


def op_counts(path: str | os.PathLike) -> dict[str, int]:
    """How many times each TFLite op occurs in the model at ``path`` (for the docs and tests)."""
    counts: dict[str, int] = {}
    for op in read_tflite(path).operators:
        counts[op.op] = counts.get(op.op, 0) + 1
    return dict(sorted(counts.items()))


#: The BlazePose models in the mediapipe wheel: ONNX file name -> path under ``mediapipe/``.
BLAZEPOSE_MODELS = {
    "pose_detection.onnx": "modules/pose_detection/pose_detection.tflite",
    "pose_landmark_full.onnx": "modules/pose_landmark/pose_landmark_full.tflite",
}


def bundled_tflite(relative: str) -> Path:
    """A model file inside the installed mediapipe package (``relative`` to its folder)."""
    try:
        import mediapipe
    except ImportError as exc:  # pragma: no cover - a broken install
        raise InputError(
            "converting the BlazePose models needs mediapipe 0.10.14 (envs/requirements.txt), "
            "whose wheel ships the .tflite files"
        ) from exc
    path = Path(os.path.dirname(mediapipe.__file__)) / relative
    if not path.is_file():
        raise InputError(
            f"{path}: not in the installed mediapipe {mediapipe.__version__}: "
            "install mediapipe==0.10.14 (the last with the pose models bundled)"
        )
    return path


def convert_to_file(tflite_path: str | os.PathLike, onnx_path: str | os.PathLike) -> Path:
    """Convert, check with ``onnx.checker`` and write ``onnx_path`` atomically (a temporary
    sibling renamed into place, so a failed run leaves no partial model)."""
    model = convert_tflite(tflite_path)
    onnx.checker.check_model(model, full_check=True)
    with atomic_path(onnx_path, suffix=".tmp.onnx") as tmp:
        onnx.save(model, tmp)
    return Path(onnx_path)


def convert_blazepose(out_dir: str | os.PathLike) -> dict[str, Path]:
    """Convert both bundled BlazePose models into ``out_dir`` (see :data:`BLAZEPOSE_MODELS`)."""
    out_dir = Path(out_dir)
    return {
        name: convert_to_file(bundled_tflite(relative), out_dir / name)
        for name, relative in BLAZEPOSE_MODELS.items()
    }
