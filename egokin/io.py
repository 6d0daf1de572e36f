"""Small file helpers shared by every egokin loader and writer (numpy only).

Three groups:

* Atomic writes: `atomic_open` / `atomic_write` and the `atomic_save_npz`,
  `atomic_write_json`, `atomic_write_text`, `atomic_pickle_dump` wrappers write
  to a temporary file in the target's directory, fsync it and `os.replace` it
  into place only when writing succeeded. A crash or an exception leaves the
  old file (or no file) behind, never a half-written one.
* Validation: `check_array`, `require_keys` and `load_npz` raise
  `FileFormatError` (a `ValueError`) with messages that name the file, the
  key, the expected shape and what was found, e.g.
  "take.npz: key 'qpos': expected shape (T, 76), got (100, 75)".
* Safe unpickling: `SafeUnpickler` / `safe_pickle_load` only rebuild numpy
  arrays, numpy scalars / dtypes and plain containers; any other global is
  refused with `UnsafePickleError` before it can run.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import pickle
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import IO, Any, NamedTuple

import _compat_pickle
import numpy as np

# A shape spec entry: an int (exact size), None (any size) or a symbol such as
# "T" (any size, but the same everywhere the symbol appears).
DimSpec = int | str | None
ShapeSpec = tuple[DimSpec, ...]


class FileFormatError(ValueError):
  """A file exists and was read, but its content is not what was expected."""


class UnsafePickleError(FileFormatError, pickle.UnpicklingError):
  """A pickle references a global that `SafeUnpickler` does not allow."""


class CorruptPickleError(FileFormatError, pickle.UnpicklingError):
  """A pickle is truncated or otherwise not a valid pickle stream."""


# ----------------------------------------------------------------------------
# Atomic writes.


def _current_umask() -> int:
  """Returns the process umask without changing it where possible."""
  try:
    with open("/proc/self/status", encoding="ascii") as f:
      for line in f:
        if line.startswith("Umask:"):
          return int(line.split()[1], 8)
  except (OSError, ValueError, IndexError):
    pass
  mask = os.umask(0o022)  # Not thread-safe, hence only the fallback.
  os.umask(mask)
  return mask


def new_file_mode(path: str | os.PathLike) -> int:
  """The permission bits an atomic write gives `path`: its current ones if
  it exists, else what `open` would (0o666 less the umask), never the 0o600
  of the temporary file it is written as."""
  try:
    return os.stat(path).st_mode & 0o7777
  except FileNotFoundError:
    return 0o666 & ~_current_umask()


def _fsync_dir(directory: str) -> None:
  """Flushes a directory entry to disk (best effort)."""
  try:
    fd = os.open(directory, os.O_RDONLY)
  except OSError:
    return
  try:
    os.fsync(fd)
  except OSError:
    pass
  finally:
    os.close(fd)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb",
                encoding: str | None = None) -> Iterator[IO[Any]]:
  """Opens a temporary file that replaces `path` when the block exits cleanly.

  The temporary file lives in the directory of `path` (so `os.replace` is an
  atomic rename), is flushed and fsynced before the rename, and gets the
  permissions of the file it replaces (or the umask default for a new file).
  If the block raises, the temporary file is removed, `path` is untouched and
  the exception propagates.

  Args:
    path: destination file. Its directory must exist.
    mode: "w"/"wt" (text, UTF-8 unless `encoding` is given) or "wb" (binary).
    encoding: text encoding for text modes.

  Yields:
    The open temporary file.
  """
  if mode not in ("w", "wt", "wb"):
    raise ValueError(
        f"atomic_open: mode must be 'w', 'wt' or 'wb', got {mode!r}")
  path = os.fspath(path)
  directory = os.path.dirname(os.path.abspath(path))
  perms = new_file_mode(path)
  fd, tmp_path = tempfile.mkstemp(
      dir=directory, prefix=f".{os.path.basename(path)}.", suffix=".tmp")
  try:
    try:
      if "b" in mode:
        f = os.fdopen(fd, "wb")
      else:
        f = os.fdopen(fd, "w", encoding=encoding or "utf-8")
    except BaseException:
      os.close(fd)
      raise
    with f:
      yield f
      f.flush()
      os.fsync(f.fileno())
    os.chmod(tmp_path, perms)
    os.replace(tmp_path, path)
  except BaseException:
    with contextlib.suppress(FileNotFoundError):
      os.unlink(tmp_path)
    raise
  _fsync_dir(directory)


def atomic_write(path: str | os.PathLike, write_fn: Callable[[IO[Any]], Any],
                 mode: str = "wb") -> None:
  """Calls `write_fn(f)` on a temporary file, then moves it onto `path`.

  Args:
    path: destination file.
    write_fn: writes the whole content to the file object it is given.
    mode: "wb" (binary) or "w" (UTF-8 text).
  """
  with atomic_open(path, mode) as f:
    write_fn(f)


def atomic_save_npz(path: str | os.PathLike, /, **arrays: Any) -> None:
  """Atomically writes `arrays` as an uncompressed .npz file at exactly `path`.

  Unlike `np.savez`, no ".npz" suffix is appended. Object arrays are refused
  (they would need pickle to load back).
  """
  converted = {}
  for key, value in arrays.items():
    arr = np.asarray(value)
    if arr.dtype.hasobject:
      raise ValueError(
          f"{os.fspath(path)}: key {key!r}: object arrays cannot be saved "
          "to .npz")
    converted[key] = arr
  atomic_write(path, lambda f: np.savez(f, **converted))


def _json_default(obj: Any) -> Any:
  if isinstance(obj, np.ndarray):
    return obj.tolist()
  if isinstance(obj, np.generic):
    return obj.item()
  if isinstance(obj, (set, frozenset)):
    return sorted(obj)
  raise TypeError(
      f"object of type {type(obj).__name__} is not JSON serializable")


def atomic_write_json(path: str | os.PathLike, obj: Any, *, indent: int = 2,
                      sort_keys: bool = False) -> None:
  """Atomically writes `obj` as JSON (with a trailing newline).

  numpy arrays and scalars are written as lists / numbers. NaN and infinity are
  refused (they are not valid JSON), before anything is written.
  """
  text = json.dumps(obj, indent=indent, sort_keys=sort_keys, allow_nan=False,
                    default=_json_default)
  atomic_write_text(path, text + "\n")


def atomic_write_text(path: str | os.PathLike, text: str,
                      encoding: str = "utf-8") -> None:
  """Atomically writes a string to `path`."""
  with atomic_open(path, "w", encoding=encoding) as f:
    f.write(text)


def atomic_pickle_dump(path: str | os.PathLike, obj: Any,
                       protocol: int = 4) -> None:
  """Atomically pickles `obj` to `path` (protocol 4 by default)."""
  atomic_write(path, lambda f: pickle.dump(obj, f, protocol=protocol))


# ----------------------------------------------------------------------------
# Validation.


class ArraySpec(NamedTuple):
  """Expected shape and dtype kind of one array (see `check_array`)."""
  shape: ShapeSpec
  dtype_kind: str | None = "f"


def format_shape_spec(shape_spec: Iterable[DimSpec]) -> str:
  """Formats a shape spec like a numpy shape: ("T", 76) -> "(T, 76)"."""
  parts = ["*" if d is None else str(d) for d in shape_spec]
  if len(parts) == 1:
    return f"({parts[0]},)"
  return "(" + ", ".join(parts) + ")"


_KIND_NAMES = {"f": "floating", "i": "signed integer", "u": "unsigned integer",
               "b": "boolean", "c": "complex", "U": "unicode string",
               "S": "byte string", "O": "object"}


def check_array(name: str, key: str, arr: Any, shape_spec: Iterable[DimSpec],
                dtype_kind: str | None = "f",
                dims: dict[str, int] | None = None) -> np.ndarray:
  """Checks one array's type, shape, dtype kind and finiteness.

  Args:
    name: what to call the source in errors (usually the file name, possibly
      followed by more context such as "data.pkl: take 'sit-01'").
    key: the array's key inside the source.
    arr: the value to check; it must already be a numpy array.
    shape_spec: expected shape; each entry is an int (exact size), None (any
      size) or a string symbol such as "T" (any size, the same wherever the
      symbol appears).
    dtype_kind: allowed numpy dtype kinds, e.g. "f" (float), "iu" (any
      integer); None accepts any dtype.
    dims: sizes already bound to symbols. Symbols first seen here are added to
      it in place, so one dict passed to several calls checks that e.g. "T"
      agrees across arrays.

  Returns:
    `arr`, unchanged.

  Raises:
    FileFormatError: naming `name`, `key`, the expected shape and what was
      found; also for NaN / inf entries in float or complex arrays.
  """
  spec = tuple(shape_spec)
  where = f"{name}: key {key!r}"
  if not isinstance(arr, np.ndarray):
    raise FileFormatError(
        f"{where}: expected a numpy array of shape {format_shape_spec(spec)}, "
        f"got {type(arr).__name__}")
  if dims is None:
    dims = {}
  bound = dict(dims)
  ok = arr.ndim == len(spec)
  if ok:
    for size, want in zip(arr.shape, spec):
      if want is None:
        continue
      if isinstance(want, str):
        if want in bound and bound[want] != size:
          ok = False
          break
        bound[want] = size
      elif size != want:
        ok = False
        break
  if not ok:
    known = [f"{s}={dims[s]}" for s in dict.fromkeys(spec)
             if isinstance(s, str) and s in dims]
    with_dims = f" with {', '.join(known)}" if known else ""
    raise FileFormatError(
        f"{where}: expected shape {format_shape_spec(spec)}{with_dims}, "
        f"got {tuple(arr.shape)}")
  if dtype_kind is not None and arr.dtype.kind not in dtype_kind:
    wanted = " or ".join(_KIND_NAMES.get(k, k) for k in dtype_kind)
    raise FileFormatError(
        f"{where}: expected a {wanted} array (dtype kind {dtype_kind!r}), "
        f"got dtype {arr.dtype}")
  if arr.dtype.kind in "fc":
    finite = np.isfinite(arr)
    if not finite.all():
      bad = int(arr.size - np.count_nonzero(finite))
      first = tuple(int(i) for i in np.argwhere(~finite)[0])
      raise FileFormatError(
          f"{where}: contains {bad} non-finite value{'s' if bad > 1 else ''} "
          f"(first at index {first})")
  dims.update(bound)
  return arr


def require_keys(name: str, mapping: Mapping[str, Any],
                 keys: Iterable[str]) -> None:
  """Raises FileFormatError naming each key of `keys` missing in `mapping`."""
  if not isinstance(mapping, Mapping):
    raise FileFormatError(
        f"{name}: expected a mapping with keys {sorted(keys)}, "
        f"got {type(mapping).__name__}")
  missing = [k for k in keys if k not in mapping]
  if missing:
    found = ", ".join(repr(k) for k in sorted(map(str, mapping))) or "none"
    raise FileFormatError(
        f"{name}: missing key{'s' if len(missing) > 1 else ''} "
        f"{', '.join(repr(k) for k in missing)} (found: {found})")


def _as_array_spec(spec: ArraySpec | ShapeSpec) -> ArraySpec:
  return spec if isinstance(spec, ArraySpec) else ArraySpec(tuple(spec))


def load_npz(path: str | os.PathLike,
             required: Mapping[str, ArraySpec | ShapeSpec],
             optional: Mapping[str, ArraySpec | ShapeSpec] | None = None
             ) -> dict[str, np.ndarray]:
  """Loads an .npz file (without pickle) and validates its arrays.

  Args:
    path: the .npz file.
    required: key -> shape spec (float arrays) or `ArraySpec(shape, kind)`.
      Symbols such as "T" must agree across all keys.
    optional: like `required`, checked only when present.

  Returns:
    All arrays of the file, keyed by name (extra keys included, unchecked).

  Raises:
    FileFormatError: for an unreadable file, missing keys, or arrays that fail
      `check_array`.
  """
  name = os.fspath(path)
  try:
    with np.load(name, allow_pickle=False) as npz:
      arrays = {k: npz[k] for k in npz.files}
  except FileNotFoundError:
    raise
  except Exception as e:  # BadZipFile, truncated members, pickled objects...
    raise FileFormatError(
        f"{name}: not a readable .npz file ({type(e).__name__}: {e})") from e
  require_keys(name, arrays, required)
  dims: dict[str, int] = {}
  for key, spec in {**required, **(optional or {})}.items():
    if key in arrays:
      spec = _as_array_spec(spec)
      check_array(name, key, arrays[key], spec.shape, spec.dtype_kind, dims)
  return arrays


# ----------------------------------------------------------------------------
# Safe unpickling.


def _numpy_pickle_functions() -> dict[str, Any]:
  """Finds numpy's pickle reconstruction functions without private imports.

  Asking numpy how it pickles its own objects gives the function objects
  whatever numpy's internal module layout (`numpy.core` in 1.x, `numpy._core`
  in 2.x), and avoids importing the deprecated `numpy.core` shim.
  """
  return {
      "_reconstruct": np.zeros(1).__reduce__()[0],
      "scalar": np.float64(0.0).__reduce__()[0],
      "_frombuffer": np.zeros(1).__reduce_ex__(5)[0],
  }


def _build_allowed_globals() -> dict[tuple[str, str], Any]:
  fns = _numpy_pickle_functions()
  allowed: dict[tuple[str, str], Any] = {
      ("numpy", "ndarray"): np.ndarray,
      ("numpy", "dtype"): np.dtype,
  }
  for core in ("numpy.core", "numpy._core"):
    allowed[(f"{core}.multiarray", "_reconstruct")] = fns["_reconstruct"]
    allowed[(f"{core}.multiarray", "scalar")] = fns["scalar"]
    allowed[(f"{core}.numeric", "_frombuffer")] = fns["_frombuffer"]
  import builtins  # pylint: disable=import-outside-toplevel
  import collections  # pylint: disable=import-outside-toplevel
  for builtin in ("dict", "list", "tuple", "set", "frozenset", "int", "float",
                  "complex", "bool", "str", "bytes", "bytearray", "slice"):
    allowed[("builtins", builtin)] = getattr(builtins, builtin)
  allowed[("collections", "OrderedDict")] = collections.OrderedDict
  allowed[("collections", "defaultdict")] = collections.defaultdict
  # Protocols 0-2 store `bytes` (e.g. numpy array buffers) as
  # `_codecs.encode(latin1_str, "latin1")`; encoding a string is harmless.
  import _codecs  # pylint: disable=import-outside-toplevel
  allowed[("_codecs", "encode")] = _codecs.encode
  return allowed


_ALLOWED_GLOBALS = _build_allowed_globals()


def _refusal_hint(module: str) -> str:
  if module.split(".")[0] == "joblib":
    return (" (this looks like a joblib.dump file; load it once with joblib in "
            "a trusted environment and re-save it with pickle protocol 4)")
  return ""


class SafeUnpickler(pickle.Unpickler):
  """An Unpickler that only rebuilds numpy arrays and plain containers.

  Allowed globals: numpy's array / scalar reconstruction functions under both
  `numpy.core` (numpy 1.x pickles) and `numpy._core` (numpy 2.x),
  `numpy.ndarray`, `numpy.dtype`, the builtins dict, list, tuple, set,
  frozenset, int, float, complex, bool, str, bytes, bytearray, slice,
  `collections.OrderedDict`, `collections.defaultdict`, and `_codecs.encode`
  (how protocols 0-2 store bytes). Python 2 names (`__builtin__`, ...) are
  mapped as `pickle` does. Anything else raises `UnsafePickleError` before
  the global is imported.
  """

  def __init__(self, file: IO[bytes], *, name: str = "<pickle>",
               encoding: str = "latin1"):
    """Creates the unpickler.

    Args:
      file: binary file object to read from.
      name: what to call the source in error messages (usually its path).
      encoding: how to decode Python 2 `str` objects; "latin1" is what numpy
        arrays pickled under Python 2 need, and does not affect Python 3
        pickles.
    """
    super().__init__(file, encoding=encoding)
    self.name = name

  def find_class(self, module: str, name: str) -> Any:
    key = (module, name)
    key = _compat_pickle.NAME_MAPPING.get(key, key)
    key = (_compat_pickle.IMPORT_MAPPING.get(key[0], key[0]), key[1])
    try:
      return _ALLOWED_GLOBALS[key]
    except KeyError:
      raise UnsafePickleError(
          f"{self.name}: refusing to load global '{key[0]}.{key[1]}': only "
          "numpy arrays and plain containers are allowed"
          f"{_refusal_hint(module)}"
      ) from None

  def persistent_load(self, pid: Any) -> Any:
    raise UnsafePickleError(
        f"{self.name}: refusing to load persistent id {pid!r}: only numpy "
        "arrays and plain containers are allowed")


def _load_stream(f: IO[bytes], name: str, encoding: str) -> Any:
  try:
    return SafeUnpickler(f, name=name, encoding=encoding).load()
  except (UnsafePickleError, OSError, MemoryError):
    raise
  except Exception as e:  # EOFError, UnpicklingError, ValueError, ...
    raise CorruptPickleError(
        f"{name}: truncated or corrupt pickle ({type(e).__name__}: {e})") from e


def safe_pickle_load(path_or_file: str | os.PathLike | IO[bytes], *,
                     encoding: str = "latin1") -> Any:
  """Loads a pickle that may only contain numpy arrays and plain containers.

  Args:
    path_or_file: a path, or a binary file object (its `name` attribute, if
      any, is used in error messages).
    encoding: see `SafeUnpickler`.

  Returns:
    The unpickled object.

  Raises:
    UnsafePickleError: the pickle references a disallowed global (nothing of
      it is imported or called).
    CorruptPickleError: the file is empty, truncated or not a pickle.
    OSError: the file cannot be opened or read.
  """
  if isinstance(path_or_file, (str, os.PathLike)):
    name = os.fspath(path_or_file)
    with open(name, "rb") as f:
      return _load_stream(f, name, encoding)
  name = str(getattr(path_or_file, "name", "<stream>"))
  return _load_stream(path_or_file, name, encoding)


def safe_pickle_loads(data: bytes, *, name: str = "<bytes>",
                      encoding: str = "latin1") -> Any:
  """Like `safe_pickle_load`, from bytes; `name` is used in error messages."""
  return _load_stream(io.BytesIO(data), name, encoding)
