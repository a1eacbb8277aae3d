"""Restricted unpicklers that read official TRAM / SMPL pickles without torch, chumpy or scipy.

TRAM's hps_track_*.npy files are np.save'd dicts of torch tensors; each tensor's storage is an
embedded torch.save byte blob (legacy stream format, or a zip archive in some versions).
SMPL_NEUTRAL.pkl pickles chumpy arrays and a scipy sparse matrix. Only the classes listed here
are resolved, so a hostile pickle cannot import arbitrary code.
"""

from __future__ import annotations

import io
import pickle
import struct
import zipfile
from collections import OrderedDict

import numpy as np

_STORAGE_DTYPES = {
    "DoubleStorage": np.float64, "FloatStorage": np.float32, "HalfStorage": np.float16,
    "LongStorage": np.int64, "IntStorage": np.int32, "ShortStorage": np.int16,
    "CharStorage": np.int8, "ByteStorage": np.uint8, "BoolStorage": np.bool_,
    "BFloat16Storage": "bfloat16",
}


class _StorageType:
    def __init__(self, name: str):
        if name not in _STORAGE_DTYPES:
            raise pickle.UnpicklingError(f"unsupported torch storage type {name}")
        self.name = name

    @property
    def dtype(self):
        return _STORAGE_DTYPES[self.name]


def _as_numpy(raw: bytes, storage_type: _StorageType, numel: int) -> np.ndarray:
    if storage_type.dtype == "bfloat16":
        bits = np.frombuffer(raw, dtype=np.uint16, count=numel).astype(np.uint32) << 16
        return bits.view(np.float32)
    return np.frombuffer(raw, dtype=storage_type.dtype, count=numel)


class _BlobUnpickler(pickle.Unpickler):
    """Reads the object pickle inside a torch.save blob; storages arrive as persistent ids."""

    def __init__(self, fh, storages: dict):
        super().__init__(fh)
        self.storages = storages

    def find_class(self, module, name):
        if module == "torch" and name.endswith("Storage"):
            return _StorageType(name)
        if module == "collections" and name == "OrderedDict":
            return OrderedDict
        raise pickle.UnpicklingError(f"refusing to load {module}.{name} from a torch storage blob")

    def persistent_load(self, pid):
        # ('storage', storage_type, key, location, numel)
        if not (isinstance(pid, tuple) and pid and pid[0] == "storage"):
            raise pickle.UnpicklingError(f"unexpected persistent id {pid!r}")
        _, storage_type, key, _location, numel = pid[:5]
        self.storages.setdefault(str(key), (storage_type, int(numel)))
        return ("storage-ref", str(key))


def _load_storage_blob(blob: bytes) -> np.ndarray:
    """Decode torch.save(storage) bytes into a flat numpy array."""
    if blob[:2] == b"PK":
        return _load_zip_blob(blob)
    fh = io.BytesIO(blob)
    for _preamble in ("magic number", "protocol version", "sys info"):
        _PlainUnpickler(fh).load()
    storages: dict = {}
    ref = _BlobUnpickler(fh, storages).load()
    keys = _PlainUnpickler(fh).load()
    data = {}
    for key in keys:
        storage_type, numel = storages[str(key)]
        (count,) = struct.unpack("<q", fh.read(8))
        itemsize = 2 if storage_type.dtype == "bfloat16" else np.dtype(storage_type.dtype).itemsize
        data[str(key)] = _as_numpy(fh.read(count * itemsize), storage_type, count)
    return data[ref[1]]


def _load_zip_blob(blob: bytes) -> np.ndarray:
    with zipfile.ZipFile(io.BytesIO(blob)) as zf:
        names = zf.namelist()
        pkl = next(n for n in names if n.endswith("data.pkl"))
        prefix = pkl[: -len("data.pkl")]
        storages: dict = {}
        ref = _BlobUnpickler(io.BytesIO(zf.read(pkl)), storages).load()
        storage_type, numel = storages[ref[1]]
        return _as_numpy(zf.read(f"{prefix}data/{ref[1]}"), storage_type, numel)


class _PlainUnpickler(pickle.Unpickler):
    """For the blob's preamble and key list: plain ints, strings, dicts and lists only."""

    def find_class(self, module, name):
        raise pickle.UnpicklingError(f"refusing to load {module}.{name}")


def _rebuild_tensor(storage, storage_offset, size, stride, *_ignored):
    flat = np.asarray(storage)
    itemsize = flat.dtype.itemsize
    if len(size) == 0:
        return np.array(flat[storage_offset])
    view = np.lib.stride_tricks.as_strided(
        flat[storage_offset:], shape=tuple(size), strides=tuple(s * itemsize for s in stride))
    return np.array(view)


def _rebuild_from_type(func, _new_type, args, _state):
    return func(*args)


def _rebuild_parameter(data, *_ignored):
    return data


def _reconstructor(cls, base, state):
    # Python 2 pickles (protocol 0/1) build instances this way; cls is always one of our stand-ins.
    if cls not in (_Chumpy, _CscMatrix, _CsrMatrix):
        raise pickle.UnpicklingError(f"refusing to rebuild {cls!r}")
    return cls.__new__(cls)


class _Chumpy:
    """Stands in for chumpy.Ch: keeps the wrapped array ('x' in its state)."""

    def __init__(self, *args, **kwargs):
        self.x = None

    def __setstate__(self, state):
        if isinstance(state, dict):
            self.x = state.get("x", state.get("a"))
        else:
            self.x = state


class _SparseMatrix:
    """Stands in for scipy.sparse csc/csr matrices: rebuilt as a dense array."""

    def __init__(self, *args, **kwargs):
        self.state = None

    def __setstate__(self, state):
        self.state = state

    def toarray(self, fmt: str) -> np.ndarray:
        s = self.state
        shape = tuple(s.get("_shape") or s.get("shape"))
        data, indices, indptr = np.asarray(s["data"]), np.asarray(s["indices"]), np.asarray(s["indptr"])
        out = np.zeros(shape, dtype=np.float64)
        for major in range(len(indptr) - 1):
            lo, hi = indptr[major], indptr[major + 1]
            if fmt == "csc":
                out[indices[lo:hi], major] = data[lo:hi]
            else:
                out[major, indices[lo:hi]] = data[lo:hi]
        return out


class _CscMatrix(_SparseMatrix):
    fmt = "csc"


class _CsrMatrix(_SparseMatrix):
    fmt = "csr"


_NUMPY_NAMES = {
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy", "ndarray"), ("numpy", "dtype"), ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
}


class SafeUnpickler(pickle.Unpickler):
    """numpy + torch-tensor + chumpy/scipy-sparse aware, everything else refused."""

    def find_class(self, module, name):
        if (module, name) in _NUMPY_NAMES:
            return super().find_class(module, name)
        if module in ("collections",) and name == "OrderedDict":
            return OrderedDict
        if module in ("builtins", "__builtin__") and name in ("set", "frozenset", "slice", "complex", "object"):
            return super().find_class("builtins", name)
        if module == "_codecs" and name == "encode":  # how protocol 2 stores bytes
            return super().find_class(module, name)
        if module in ("copy_reg", "copyreg") and name == "_reconstructor":
            return _reconstructor
        if module == "torch._utils" and name == "_rebuild_tensor_v2":
            return _rebuild_tensor
        if module == "torch._utils" and name == "_rebuild_parameter":
            return _rebuild_parameter
        if module == "torch._tensor" and name == "_rebuild_from_type_v2":
            return _rebuild_from_type
        if module == "torch.storage" and name == "_load_from_bytes":
            return _load_storage_blob
        if module.startswith("chumpy"):
            return _Chumpy
        if module.startswith("scipy.sparse"):
            if name.startswith("csc"):
                return _CscMatrix
            if name.startswith("csr"):
                return _CsrMatrix
        raise pickle.UnpicklingError(f"refusing to load {module}.{name}: not a type a TRAM or SMPL file holds")


def plain(value):
    """Replace the stand-in objects by numpy arrays, recursively."""
    if isinstance(value, _Chumpy):
        return plain(value.x)
    if isinstance(value, _SparseMatrix):
        return value.toarray(value.fmt)
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(plain(v) for v in value)
    if isinstance(value, np.ndarray) and value.dtype == object:
        if value.ndim == 0:
            return plain(value.item())
        return np.array([plain(v) for v in value.ravel()], dtype=object).reshape(value.shape)
    return value


def load_pickle(path) -> object:
    with open(path, "rb") as fh:
        return plain(SafeUnpickler(fh, encoding="latin1").load())


def load_npy_object(path) -> object:
    """np.load(path, allow_pickle=True).item() for a 0-d object .npy, through SafeUnpickler."""
    with open(path, "rb") as fh:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
        else:
            shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
        if not dtype.hasobject:
            fh.seek(0)
            return np.load(fh, allow_pickle=False)
        arr = SafeUnpickler(fh, encoding="latin1").load()
    return plain(arr)
