"""The TFLite model file read without a schema package: a small flatbuffer reader over
``struct`` following the field numbering of TFLite's ``schema.fbs`` (tensors, buffers, operators,
sparsity), and the expansion of TFLite's sparse tensors (:func:`densify`). The converter that
uses it: :mod:`physmotion.keypoints.detectors.tflite_to_onnx`.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from physmotion.errors import InputError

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
