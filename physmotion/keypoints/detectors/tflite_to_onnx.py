"""Our own TFLite -> ONNX converter, for the two BlazePose models that ship in mediapipe.

Why our own: the bundled ``.tflite`` files store their weights as float16, some of them as
TFLite *sparse* tensors, and the graph expands them at load time with ``DENSIFY`` and
``DEQUANTIZE`` ops, which no ONNX runtime has. We read the flatbuffer ourselves (a small
reader over ``struct``, following the field numbering of TFLite's ``schema.fbs``; no schema
package needed), fold every chain of constant ``DENSIFY`` / ``DEQUANTIZE`` into a float32
initializer, and translate the remaining ops one by one into standard ONNX ops (opset
:data:`OPSET`) with :mod:`onnx.helper`.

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
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from physmotion.errors import InputError

#: ONNX opset of the converted graphs (onnxruntime >= 1.14 runs it).
OPSET = 17

# --------------------------------------------------------------------------------------------
# Flatbuffer reading


class _Table:
    """One flatbuffer table: field ``slot`` is the field's position in the schema, counting a
    union as two slots (its type byte, then the table)."""

    __slots__ = ("buf", "pos", "vtable", "vtable_len")

    def __init__(self, buf: bytes, pos: int):
        self.buf = buf
        self.pos = pos
        self.vtable = pos - struct.unpack_from("<i", buf, pos)[0]
        self.vtable_len = struct.unpack_from("<H", buf, self.vtable)[0]

    def _offset(self, slot: int) -> int:
        entry = 4 + 2 * slot
        if entry >= self.vtable_len:
            return 0
        return struct.unpack_from("<H", self.buf, self.vtable + entry)[0]

    def has(self, slot: int) -> bool:
        return self._offset(slot) != 0

    def scalar(self, slot: int, fmt: str, default: float | int = 0) -> float | int:
        off = self._offset(slot)
        if off == 0:
            return default
        return struct.unpack_from("<" + fmt, self.buf, self.pos + off)[0]

    def _target(self, slot: int) -> int | None:
        off = self._offset(slot)
        if off == 0:
            return None
        at = self.pos + off
        return at + struct.unpack_from("<I", self.buf, at)[0]

    def table(self, slot: int) -> _Table | None:
        at = self._target(slot)
        return None if at is None else _Table(self.buf, at)

    def _vector(self, slot: int) -> tuple[int, int] | None:
        at = self._target(slot)
        if at is None:
            return None
        return at + 4, struct.unpack_from("<I", self.buf, at)[0]

    def tables(self, slot: int) -> list[_Table]:
        vec = self._vector(slot)
        if vec is None:
            return []
        start, n = vec
        out = []
        for i in range(n):
            at = start + 4 * i
            out.append(_Table(self.buf, at + struct.unpack_from("<I", self.buf, at)[0]))
        return out

    def array(self, slot: int, dtype: str) -> np.ndarray | None:
        vec = self._vector(slot)
        if vec is None:
            return None
        start, n = vec
        return np.frombuffer(self.buf, dtype=np.dtype(dtype), count=n, offset=start).copy()

    def string(self, slot: int) -> str | None:
        vec = self._vector(slot)
        if vec is None:
            return None
        start, n = vec
        return self.buf[start : start + n].decode("utf-8")


# --------------------------------------------------------------------------------------------
# The TFLite model, as far as the converter needs it

#: TFLite TensorType -> numpy dtype.
TENSOR_DTYPES = {
    0: np.float32,
    1: np.float16,
    2: np.int32,
    3: np.uint8,
    4: np.int64,
    6: np.bool_,
    7: np.int16,
    9: np.int8,
}

#: BuiltinOperator codes of the ops we convert (schema.fbs numbering).
BUILTIN_OPS = {
    0: "ADD",
    2: "CONCATENATION",
    3: "CONV_2D",
    4: "DEPTHWISE_CONV_2D",
    5: "DEPTH_TO_SPACE",
    6: "DEQUANTIZE",
    14: "LOGISTIC",
    17: "MAX_POOL_2D",
    22: "RESHAPE",
    23: "RESIZE_BILINEAR",
    34: "PAD",
    124: "DENSIFY",
}

# SparseIndexVector union members: Int32Vector, Uint16Vector, Uint8Vector
_INDEX_VECTOR_DTYPES = {1: "<i4", 2: "<u2", 3: "u1"}


@dataclass(frozen=True)
class DimensionMetadata:
    """One traversal level of a sparse tensor: ``dense`` (``dense_size`` implicit coordinates)
    or CSR (``segments[p]:segments[p + 1]`` are the entries of parent position ``p`` and
    ``indices`` their coordinates along this level)."""

    dense: bool
    dense_size: int
    segments: np.ndarray | None = None
    indices: np.ndarray | None = None


@dataclass(frozen=True)
class SparsityParameters:
    """TFLite's sparse encoding (a variant of TACO): the dense dims ``d0..dn-1`` (plus ``k``
    block dims) are traversed in ``traversal_order``; ``block_map[b]`` is the original dim that
    block dim ``n + b`` subdivides; ``dim_metadata`` has one entry per traversal level."""

    traversal_order: tuple[int, ...]
    block_map: tuple[int, ...]
    dim_metadata: tuple[DimensionMetadata, ...]


@dataclass(frozen=True)
class TfliteTensor:
    name: str
    shape: tuple[int, ...]
    dtype: type
    data: np.ndarray | None  # constant's stored values (flat if sparse), else None
    sparsity: SparsityParameters | None


@dataclass(frozen=True)
class TfliteOperator:
    op: str
    inputs: tuple[int, ...]  # -1: optional input left out
    outputs: tuple[int, ...]
    options: _Table | None


@dataclass(frozen=True)
class TfliteModel:
    """The first subgraph of a TFLite model."""

    tensors: tuple[TfliteTensor, ...]
    operators: tuple[TfliteOperator, ...]
    inputs: tuple[int, ...]
    outputs: tuple[int, ...]


def _read_index_vector(meta: _Table, type_slot: int, slot: int) -> np.ndarray | None:
    kind = int(meta.scalar(type_slot, "B"))
    table = meta.table(slot)
    if table is None or kind == 0:
        return None
    return table.array(0, _INDEX_VECTOR_DTYPES[kind]).astype(np.int64)


def _read_sparsity(table: _Table) -> SparsityParameters:
    levels = []
    for meta in table.tables(2):
        levels.append(
            DimensionMetadata(
                dense=int(meta.scalar(0, "b")) == 0,
                dense_size=int(meta.scalar(1, "i")),
                segments=_read_index_vector(meta, 2, 3),
                indices=_read_index_vector(meta, 4, 5),
            )
        )
    block_map = table.array(1, "<i4")
    return SparsityParameters(
        traversal_order=tuple(int(v) for v in table.array(0, "<i4")),
        block_map=() if block_map is None else tuple(int(v) for v in block_map),
        dim_metadata=tuple(levels),
    )


def read_tflite(path: str | os.PathLike) -> TfliteModel:
    """Parse a ``.tflite`` file's first subgraph; ``InputError`` if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: TFLite model not found")
    buf = path.read_bytes()
    if len(buf) < 8 or buf[4:8] != b"TFL3":
        raise InputError(f"{path}: not a TFLite flatbuffer (no 'TFL3' identifier)")
    model = _Table(buf, struct.unpack_from("<I", buf, 0)[0])
    op_names = []
    for code in model.tables(1):
        # the int32 field wins over the legacy byte once codes outgrew 127 (TFLite's rule)
        builtin = max(int(code.scalar(0, "b")), int(code.scalar(3, "i")))
        op_names.append(BUILTIN_OPS.get(builtin, f"builtin {builtin}"))
    buffers = model.tables(4)
    subgraphs = model.tables(2)
    if not subgraphs:
        raise InputError(f"{path}: the TFLite model has no subgraph")
    graph = subgraphs[0]
    tensors = []
    for t in graph.tables(0):
        type_code = int(t.scalar(1, "b"))
        if type_code not in TENSOR_DTYPES:
            raise InputError(f"{path}: tensor {t.string(3)!r} has TFLite type {type_code}")
        dtype = TENSOR_DTYPES[type_code]
        data = None
        buffer_index = int(t.scalar(2, "I"))
        if buffer_index:
            raw = buffers[buffer_index].array(0, "u1")
            if raw is None or raw.size == 0:  # a model over 2 GB keeps its data after the tables
                offset = int(buffers[buffer_index].scalar(1, "Q"))
                size = int(buffers[buffer_index].scalar(2, "Q"))
                if offset > 1:
                    raw = np.frombuffer(buf, np.uint8, count=size, offset=offset).copy()
            if raw is not None and raw.size:
                data = raw.view(np.dtype(dtype).newbyteorder("<")).astype(dtype)
        sparsity_table = t.table(6)
        shape_arr = t.array(0, "<i4")
        tensors.append(
            TfliteTensor(
                name=t.string(3) or f"tensor_{len(tensors)}",
                shape=() if shape_arr is None else tuple(int(v) for v in shape_arr),
                dtype=dtype,
                data=data,
                sparsity=None if sparsity_table is None else _read_sparsity(sparsity_table),
            )
        )
    operators = []
    for op in graph.tables(3):
        inputs = op.array(1, "<i4")
        outputs = op.array(2, "<i4")
        operators.append(
            TfliteOperator(
                op=op_names[int(op.scalar(0, "I"))],
                inputs=() if inputs is None else tuple(int(v) for v in inputs),
                outputs=() if outputs is None else tuple(int(v) for v in outputs),
                options=op.table(4),
            )
        )
    return TfliteModel(
        tensors=tuple(tensors),
        operators=tuple(operators),
        inputs=tuple(int(v) for v in graph.array(1, "<i4")),
        outputs=tuple(int(v) for v in graph.array(2, "<i4")),
    )


# --------------------------------------------------------------------------------------------
# Constant folding: DENSIFY and DEQUANTIZE


def densify(values: np.ndarray, shape: tuple[int, ...], sparsity: SparsityParameters) -> np.ndarray:
    """The dense tensor of ``shape`` that TFLite's sparse encoding ``(values, sparsity)`` stores.

    The levels are expanded in traversal order, vectorised over all entries of a level: a dense
    level multiplies every parent by its ``dense_size`` coordinates (child position =
    ``parent * size + j``), a CSR level gives parent ``p`` the children
    ``segments[p]..segments[p + 1] - 1`` at coordinates ``indices[child]``. The leaves come
    out in storage order, so leaf ``k`` holds ``values[k]``. Block coordinates then combine as
    ``original = block_coordinate * block_size + within_block``.
    """
    rank = len(shape)
    order = sparsity.traversal_order
    levels = sparsity.dim_metadata
    if len(levels) != len(order) or sorted(order) != list(range(len(order))):
        raise ValueError("sparse tensor: traversal_order and dim_metadata do not match")
    n_block = len(order) - rank
    if n_block != len(sparsity.block_map):
        raise ValueError("sparse tensor: block_map does not match the block dims")
    positions = np.zeros(1, dtype=np.int64)  # one root parent
    coords: list[np.ndarray] = []
    for level in levels:
        if level.dense:
            size = level.dense_size
            coords = [np.repeat(c, size) for c in coords]
            coords.append(np.tile(np.arange(size, dtype=np.int64), positions.size))
            positions = (positions[:, None] * size + np.arange(size)).ravel()
        else:
            if level.segments is None or level.indices is None:
                raise ValueError("sparse tensor: a CSR level lacks its segments or indices")
            starts = level.segments[positions]
            counts = level.segments[positions + 1] - starts
            children = np.repeat(starts - np.cumsum(counts) + counts, counts) + np.arange(
                counts.sum()
            )
            coords = [np.repeat(c, counts) for c in coords]
            coords.append(level.indices[children])
            positions = children
    if positions.size != values.size:
        raise ValueError(
            f"sparse tensor: the encoding has {positions.size} entries, the buffer {values.size}"
        )
    original = [np.zeros(values.size, dtype=np.int64) for _ in range(rank)]
    for level_index in range(rank):
        original[order[level_index]] = coords[level_index]
    block_size = [0] * n_block
    for level_index in range(rank, len(order)):
        block = order[level_index] - rank
        block_size[block] = levels[level_index].dense_size
    for level_index in range(rank, len(order)):
        block = order[level_index] - rank
        dim = sparsity.block_map[block]
        original[dim] = original[dim] * block_size[block] + coords[level_index]
    dense = np.zeros(shape, dtype=values.dtype)
    dense[tuple(original)] = values
    return dense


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
    from physmotion.io.atomic import atomic_path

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
