"""The off-line simulator's compiled kernels: numba, just in time or ahead of time.

The learner loop, the motion-form walks and Karp's recursion are plain Python functions
decorated with :func:`kernel`. By default they run as numba JIT functions, compiled once and
cached on disk (``cache=True``); numba itself is imported only when a kernel is first called.
Importing numba and starting its compiler costs about 0.5 s of every fresh process, more than
``qlab learn`` needs for a whole session, so the same functions can also be compiled ahead of
time, once per install, into one extension module that needs no numba at run time::

    qlab compile        # or python -m qlab.offline.compiled; 7-20 s, then qlab learn starts in ~0.4 s

``qlab learn`` does this by itself the first time it runs without a current build (once per
install and per qlab update, announced on stderr), so only its first run pays the compilation.

The module is stored beside numba's cache (``lab/offline/__pycache__``) under a name that
hashes the kernels' source, this module, Python's ABI and NumPy's version, so an edited kernel
is never run from a stale build: without a matching build the JIT path is used. Set
``QLAB_KERNELS=jit`` to force the JIT path, ``QLAB_KERNELS=aot`` to require the build (the tests
compare both paths bit for bit).

Entry points (the kernels called from Python) declare their argument types in a small
notation (``"f8[:, :]"`` a C-contiguous float64 matrix, ``"i8"`` an int64 scalar, a tuple for
a tuple argument); the ahead-of-time wrapper converts every argument to exactly that type
before the call, because compiled code reads memory by the declared layout and would misread
anything else. Arrays the kernel writes to are created by the callers in the right type, so
the conversion never copies them.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import json
import os
import shutil
import sys
import sysconfig
import tempfile
from pathlib import Path

import numpy as np
from qlab.errors import QlabError
from qlab.formats.h5io import pid_alive

__all__ = ["kernel", "aot_path", "aot_available", "backend", "build", "ensure_built"]

_HERE = Path(__file__).resolve().parent
_SOURCES = ("learners.py", "evaluation.py", "exact.py", "compiled.py")
_MODULES = ("qlab.offline.learners", "qlab.offline.evaluation", "qlab.offline.exact")
_DTYPES = {"f8": np.float64, "i8": np.int64, "i4": np.int32, "u8": np.uint64, "b1": np.bool_}

_registry: dict[str, list[_Kernel]] = {}
_aot_module = None
_aot_checked = False


class _Kernel:
    """A kernel: its Python function, numba options, and (entry points) its signature."""

    def __init__(self, func, options: dict, signature):
        self.py_func = func
        self.options = options
        self.signature = signature
        self.__name__ = func.__name__
        self.__qualname__ = func.__qualname__
        self.__doc__ = func.__doc__
        self.__module__ = func.__module__
        self._impl = None

    def __call__(self, *args):
        impl = self._impl
        if impl is None:
            impl = self._impl = _resolve(self)
        return impl(*args)


def kernel(signature=None, **options):
    """Decorator: a numba kernel (``numba.njit(cache=True, **options)``) resolved on first call.

    Args:
        signature: for entry points called from Python, ``(return, (arg, ...))`` in the notation
            of the module docstring; helpers called only from other kernels give None.
        **options: further numba.njit options (e.g. ``inline="always"``).
    """

    def wrap(func):
        k = _Kernel(func, options, signature)
        _registry.setdefault(func.__module__, []).append(k)
        return k

    return wrap


def _digest() -> str:
    h = hashlib.sha256()
    for name in _SOURCES:
        h.update((_HERE / name).read_bytes())
    h.update(sysconfig.get_config_var("EXT_SUFFIX").encode())
    h.update(np.__version__.encode())
    return h.hexdigest()[:16]


def _module_name() -> str:
    return f"qlab_kernels_{_digest()}"


def aot_path() -> Path:
    """Where the ahead-of-time module for the current source lives (it may not exist)."""
    return _HERE / "__pycache__" / f"{_module_name()}{sysconfig.get_config_var('EXT_SUFFIX')}"


def _seal_path(path: Path) -> Path:
    """The record of a built module's size and SHA-256, written beside it when it is built."""
    return path.with_name(path.name + ".sha256")


def _sealed(path: Path) -> bool:
    """Whether ``path`` is the file its build recorded (size and SHA-256): a truncated or edited module is not.

    Loading a truncated extension module can kill the process (SIGBUS) before Python can raise, so
    the file is checked before it is ever mapped.
    """
    try:
        seal = json.loads(_seal_path(path).read_text())
        if path.stat().st_size != int(seal["size"]):
            return False
        return hashlib.sha256(path.read_bytes()).hexdigest() == seal["sha256"]
    except (OSError, ValueError, KeyError, TypeError):
        return False


def _load_aot():
    global _aot_module, _aot_checked
    if _aot_checked:
        return _aot_module
    _aot_checked = True
    mode = os.environ.get("QLAB_KERNELS", "").lower()
    if mode == "jit":
        return None
    path = aot_path()
    if not path.is_file():
        if mode == "aot":
            raise QlabError(f"QLAB_KERNELS=aot but no build for this source at {path.name}; run qlab compile")
        return None
    if not _sealed(path):
        if mode == "aot":
            raise QlabError(f"QLAB_KERNELS=aot but the build at {path.name} is damaged; run qlab compile")
        print(
            f"qlab: note: the compiled kernels ({path.name}) are damaged or unrecorded; using numba's JIT "
            "(qlab compile rebuilds them)",
            file=sys.stderr,
        )
        return None
    name = path.name.split(".")[0]
    loader = importlib.machinery.ExtensionFileLoader(name, str(path))
    spec = importlib.util.spec_from_file_location(name, str(path), loader=loader)
    try:
        module = importlib.util.module_from_spec(spec)
        loader.exec_module(module)
    except ImportError:  # a broken build falls back to the JIT path
        if mode == "aot":
            raise
        return None
    _aot_module = module
    return module


def aot_available() -> bool:
    """Whether kernels run from an ahead-of-time build (else numba JIT)."""
    return _load_aot() is not None


def backend() -> str:
    """How the kernels of this process run: "aot" or "jit"."""
    return "aot" if aot_available() else "jit"


def _export_name(k: _Kernel) -> str:
    return f"{k.__module__.rsplit('.', 1)[-1]}__{k.__name__}"


def _resolve(k: _Kernel):
    module = _load_aot()
    if module is not None and k.signature is not None and hasattr(module, _export_name(k)):
        return _aot_caller(getattr(module, _export_name(k)), k.signature[1])
    _activate_jit(k.__module__)
    return k._impl


def _activate_jit(module_name: str) -> None:
    """Replace every kernel of a module by its numba dispatcher.

    The module's globals are replaced too, so kernels calling kernels compile against
    dispatchers.
    """
    import numba

    namespace = sys.modules[module_name].__dict__
    for k in _registry.get(module_name, []):
        if k._impl is None:
            k._impl = numba.njit(cache=True, **k.options)(k.py_func)
        namespace[k.__name__] = k._impl


# ----------------------------------------------------------------------------- ahead of time


def _parse(spec):
    """``(dtype, ndim)`` of one argument spec, a list of them for a tuple, None for "none"."""
    if isinstance(spec, tuple):
        return [_parse(x) for x in spec]
    if spec == "none":
        return None
    base, _, dims = spec.partition("[")
    return _DTYPES[base.strip()], dims.count(":")


def _convert(value, parsed):
    if isinstance(parsed, list):
        return tuple(_convert(v, p) for v, p in zip(value, parsed, strict=True))
    dtype, ndim = parsed
    if ndim == 0:
        return bool(value) if dtype is np.bool_ else dtype(value).item()
    arr = np.ascontiguousarray(value, dtype=dtype)
    if arr.ndim != ndim:
        raise ValueError(f"kernel argument has {arr.ndim} dimensions, expected {ndim}")
    return arr if arr.flags.writeable else arr.copy()


def _aot_caller(func, arg_specs):
    parsed = [_parse(s) for s in arg_specs]

    def call(*args):
        return func(*(_convert(a, p) for a, p in zip(args, parsed, strict=True)))

    return call


def _numba_type(spec):
    return _numba_parsed(_parse(spec))


def _numba_parsed(parsed):
    from numba import types

    if parsed is None:
        return types.none
    if isinstance(parsed, list):
        return types.Tuple(tuple(_numba_parsed(p) for p in parsed))
    dtype, ndim = parsed
    scalar = {
        np.float64: types.float64,
        np.int64: types.int64,
        np.int32: types.int32,
        np.uint64: types.uint64,
        np.bool_: types.boolean,
    }[dtype]
    return scalar if ndim == 0 else types.Array(scalar, ndim, "C")


def _remove_dead_staging(folder: Path) -> None:
    """Remove the staging folders of kernel builds whose process is gone (a killed ``qlab compile``)."""
    for d in folder.glob(".qlab-build-*"):
        parts = d.name.split("-")
        pid = int(parts[2]) if len(parts) > 3 and parts[2].isdigit() else None
        if pid is None or not pid_alive(pid):
            shutil.rmtree(d, ignore_errors=True)


def build(path: Path | None = None) -> Path:
    """Compile every entry-point kernel ahead of time into one extension module.

    Args:
        path: output file (default :func:`aot_path`, where the kernels look for it).

    Returns:
        The written module's path.
    """
    import importlib
    import warnings

    try:
        with warnings.catch_warnings():  # numba marks pycc "pending deprecation"; it is what builds this
            warnings.simplefilter("ignore")
            from numba.pycc import CC
    except ImportError:
        raise QlabError("this numba has no ahead-of-time compiler (numba.pycc); the JIT kernels still work") from None

    for name in _MODULES:
        importlib.import_module(name)
        _activate_jit(name)
    target = Path(path) if path is not None else aot_path()
    target.parent.mkdir(parents=True, exist_ok=True)
    name = target.name.split(".")[0]
    cc = CC(name)
    _remove_dead_staging(target.parent)
    staging = Path(tempfile.mkdtemp(prefix=f".qlab-build-{os.getpid()}-", dir=target.parent))  # never half a file
    cc.output_dir = str(staging)
    cc.verbose = False
    for module_name in _MODULES:
        for k in _registry.get(module_name, []):
            if k.signature is None:
                continue
            ret, args = k.signature
            sig = _numba_type(ret)(*[_numba_type(a) for a in args])
            cc.export(_export_name(k), sig)(k.py_func)
    try:
        if not cc._exported_functions:
            raise RuntimeError("no entry-point kernels registered")
        cc.compile()
        built = staging / f"{name}{sysconfig.get_config_var('EXT_SUFFIX')}"
        seal = {"size": built.stat().st_size, "sha256": hashlib.sha256(built.read_bytes()).hexdigest()}
        seal_tmp = staging / "seal.json"
        seal_tmp.write_text(json.dumps(seal))
        _seal_path(target).unlink(missing_ok=True)  # a reader between the two renames sees "unrecorded": JIT
        built.replace(target)
        seal_tmp.replace(_seal_path(target))
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    if path is None:  # builds of older sources are never loaded again
        for old in target.parent.glob("qlab_kernels_*"):
            if old not in (target, _seal_path(target)):
                old.unlink(missing_ok=True)
    return target


def ensure_built(notify=None) -> bool:
    """Build the ahead-of-time module for the current source unless one exists: once per install.

    Does nothing under ``QLAB_KERNELS=jit``, when the package directory is read-only, or while
    another process holds the build lock (that process is building it; this one uses numba).
    A failed build (no C compiler, say) is not an error: the JIT path still works.

    Args:
        notify: called with one line before a build starts (e.g. to print it on stderr).

    Returns:
        Whether this process's kernels now run ahead of time.
    """
    global _aot_checked
    if os.environ.get("QLAB_KERNELS", "").lower() == "jit":
        return False
    if aot_available():
        return True
    target = aot_path()
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        lock = open(target.parent / ".qlab-kernels.lock", "w")  # noqa: SIM115  (held for the build)
    except OSError:
        return False
    try:
        import fcntl

        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except (ImportError, OSError):
        lock.close()
        return False
    try:
        if not target.is_file():
            if notify is not None:
                notify("compiling the learning kernels for this install, once (about 10 s; QLAB_KERNELS=jit skips it)")
            try:
                build()
            except Exception:  # a missing compiler or linker: numba JIT it is
                return False
            finally:
                _deactivate_jit()
        _aot_checked = False
        return aot_available()
    finally:
        lock.close()


def _deactivate_jit() -> None:
    """Undo :func:`_activate_jit` (which :func:`build` needs) so kernels resolve again on first call."""
    for module_name, kernels in _registry.items():
        namespace = sys.modules[module_name].__dict__
        for k in kernels:
            k._impl = None
            namespace[k.__name__] = k


def main() -> None:
    """``python -m qlab.offline.compiled``: build the ahead-of-time kernels for this install."""
    import time

    from qlab.offline import compiled  # not __main__'s copy: the kernels registered with this one

    t0 = time.perf_counter()
    path = compiled.build()
    print(f"built {path.name} in {time.perf_counter() - t0:.0f} s; qlab's kernels now run without numba")


if __name__ == "__main__":
    main()
