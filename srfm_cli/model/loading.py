"""How srfm's compiled code is found in its cache and loaded (numba's cache locator and load path).

Nothing here changes compiled code, only where it is kept and how a process loads it, so this
file is not part of the compiled-code cache's key. It is imported with the package
:mod:`srfm_cli.model` (before numba: see :func:`_import_numba`), and so before any of srfm's
compiled functions is declared.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import struct
import sys
import tempfile
import threading
import weakref
from pathlib import Path

import numpy as np


class _YamlOnUse:
    """numba's ``yaml`` module, imported when numba first reads a configuration file with it.
    PyYAML is numba's optional dependency, not srfm's: the stand-in is set only where it is
    installed (see :func:`_import_numba`)."""

    def __getattr__(self, name):
        import yaml

        return getattr(yaml, name)


def _import_numba() -> None:
    """Import numba without PyYAML where it would not read a configuration file with it.

    numba's configuration imports PyYAML (~45 ms) in case a ``.numba_config.yaml`` lies in the
    working folder. Where none does (and PyYAML is not imported already), numba is imported with
    PyYAML hidden, then given a stand-in that imports PyYAML at its first use: numba reads the
    file again before it compiles (``reload_config``), and finds it, and PyYAML, as it would have.
    """
    if "numba" in sys.modules or "yaml" in sys.modules or os.path.isfile(".numba_config.yaml"):
        return
    import importlib.util

    sys.modules["yaml"] = None  # (an import of it raises ImportError)
    try:
        import numba.core.config as config
    finally:
        if "yaml" in sys.modules and sys.modules["yaml"] is None:
            del sys.modules["yaml"]
    if not getattr(config, "_HAVE_YAML", True) and not hasattr(config, "yaml") and \
            importlib.util.find_spec("yaml") is not None:
        config.yaml, config._HAVE_YAML = _YamlOnUse(), True


_import_numba()

from numba.core import caching  # noqa: E402

PACKAGE = Path(__file__).resolve().parents[1]

class PackageCacheLocator(caching._CacheLocator):
    """numba's cache locator for srfm's own source files: the cache of ``srfm_cli/<dir>/<file>.py``
    lies in ``<srfm cache>/<source digest>/srfm_cli/<dir>``, keyed on the content of the package's
    compiled sources (the digest of :func:`srfm_cli._source_digest`), its import name and the
    file's place in the package, not on its absolute path. numba's own locators key it on the absolute path of the
    source folder, so that a second checkout, a moved folder or a new virtual environment of the
    same sources compiled everything again (~2 minutes). Files outside the package (a plug-in's
    law) keep numba's locators."""

    def __init__(self, py_func, py_file, place: tuple[str, str] | None = None):
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        place = place or _place(py_file)
        if place is None:
            raise ValueError(f"{py_file}: not a source file of srfm_cli, or its cache folder cannot be written")
        self._cache_path, self._stamp = place

    def get_cache_path(self):
        return self._cache_path

    def get_source_stamp(self):
        return self._stamp

    def get_disambiguator(self):
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func, py_file):
        place = _place(py_file)
        return None if place is None else cls(py_func, py_file, place)


@functools.cache
def _place(py_file: str) -> tuple[str, str] | None:
    """The cache folder of a source file of the package (made and checked writable) and the
    file's stamp (the digest of its content); None for a file outside the package or a cache
    folder that cannot be written (numba's other locators then, or none: compiled in memory).
    Once per file and process: the package's ~100 compiled functions lie in ~15 files, and
    finding the place per function (the path resolved twice, a temporary file written, the
    file read and hashed) cost ~0.3 ms each, 30 ms of every process's start."""
    from .. import compiled_cache_root

    try:
        rel = Path(py_file).resolve().relative_to(PACKAGE).parent
    except (ValueError, OSError):
        return None
    # the package's import name too: cached code refers to its modules by name (a copy of the
    # sources imported under another name, as benchmarks/bench_ab.py does, has its own cache)
    path = str(compiled_cache_root().joinpath(PACKAGE.name, *rel.parts))
    try:
        os.makedirs(path, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()  # (numba's check that the folder is writable)
        with open(py_file, "rb") as fh:
            stamp = hashlib.sha256(fh.read()).hexdigest()
    except OSError:
        return None
    return path, stamp


def _install_locator() -> None:
    impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl
    if PackageCacheLocator not in impl._locator_classes:
        impl._locator_classes.insert(0, PackageCacheLocator)


_install_locator()


def _load_without_refresh() -> None:
    """Load cached code without refreshing numba's whole target first.

    numba's ``Cache.load_overload`` calls ``target_context.refresh()`` before every load. Its
    first call in a process imports ~40 modules of lowering implementations (``numba.np.linalg``,
    ``numba.cpython.charseq``, the random generators, the typed containers ...) and installs their
    registries: 0.5-0.67 s measured here, 60% of loading a run's compiled code, paid by the
    first run of every process, serially. A cached function needs none of it: its machine code
    is ready, and what it calls at run time is numba's runtime (initialised here, as the refresh
    would) and its C helpers. Whatever compiles (a cache miss, a plug-in's law) still refreshes
    first, as numba's compiler does that itself (``CompilerBase``), as does a lowering lookup.
    The modules that loaded functions' environments name are not imported either (see
    :func:`_environment_without_import`); scipy's Cython BLAS and LAPACK, which numba's C helpers
    call, are loaded alone. And
    numba's timing events on LLVM calls are off while a load runs (see the body).

    Only numba's method is replaced, and only where it has the shape assumed here (its body is
    the same in numba 0.59 to 0.68); the replacement takes this path for srfm's own functions on
    the CPU (those :class:`PackageCacheLocator` finds) and hands every other load (a plug-in's
    law, a library caller's code, another target) to numba's own method, refresh included.
    """
    cache = caching.Cache
    load = getattr(cache, "load_overload", None)
    if getattr(load, "_srfm", False) or not all(
            hasattr(cache, name) for name in ("_load_overload", "_guard_against_spurious_io_errors")):
        return
    from numba.core.cpu import CPUContext
    from numba.core.runtime import rtsys

    if not callable(getattr(rtsys, "initialize", None)):
        return

    import llvmlite.binding.ffi as ffi

    from .. import lapack

    llvm_lock = getattr(getattr(ffi, "lib", None), "_lock", None)
    if not (isinstance(getattr(llvm_lock, "_cblist", None), list) and hasattr(llvm_lock, "_lock")):
        llvm_lock = None

    def load_overload(self, sig, target_context):
        if not (isinstance(getattr(getattr(self, "_impl", None), "locator", None), PackageCacheLocator)
                and isinstance(target_context, CPUContext)):
            return load(self, sig, target_context)
        if not getattr(rtsys, "_init", False):
            with _lazy_linking():  # (the runtime's own functions from srfm's cache: see _cached_runtime)
                rtsys.initialize(target_context)
        # numba imports scipy.linalg's Cython BLAS and LAPACK modules by name (its np.linalg module
        # when it is imported, as the environment of loaded code that uses np.linalg; its C
        # helpers at their first call), which by the usual import is all of scipy.linalg: they
        # are loaded alone first (a dictionary lookup once done)
        lapack.load()
        if llvm_lock is None:
            with self._guard_against_spurious_io_errors(), _lazy_linking():
                return self._load_overload(sig, target_context)
        # numba times every call into LLVM by two events (for its compile statistics), and a
        # load makes ~7,700 such calls (the defined symbols of each library: their names and
        # linkage, one call each): 0.1-0.3 s of a process's loads. The events are off while it
        # loads, taken under LLVM's own lock, so that no call under way sees one event only
        # (the list itself stays: a callback registered meanwhile is kept)
        with llvm_lock._lock:
            callbacks = llvm_lock._cblist[:]
            llvm_lock._cblist.clear()
        try:
            with self._guard_against_spurious_io_errors(), _lazy_linking():
                return self._load_overload(sig, target_context)
        finally:
            with llvm_lock._lock:
                llvm_lock._cblist[:0] = callbacks

    load_overload._srfm = True
    load_overload.__doc__ = load.__doc__
    cache.load_overload = load_overload


# Elf64_Sym: name offset, type and binding, visibility, section index, value, size
_ELF_SYM = np.dtype([("name", "<u4"), ("info", "u1"), ("other", "u1"), ("shndx", "<u2"), ("value", "<u8"),
                     ("size", "<u8")])
_LAZY = threading.local()  # .on: srfm's own load under way on this thread


@contextlib.contextmanager
def _lazy_linking():
    outer = getattr(_LAZY, "on", False)
    _LAZY.on = True
    try:
        yield
    finally:
        _LAZY.on = outer


def _elf_symbols(obj) -> tuple[set[str], set[str]] | None:
    """The symbols an ELF-64 little-endian object file defines (section index not undefined,
    neither section nor file symbols) and those it refers to undefined; None for any other
    format, a table that does not read, extended section numbering, or no symbol defined
    (numba's own way is taken then)."""
    obj = bytes(obj)
    try:
        if obj[:6] != b"\x7fELF\x02\x01":
            return None
        (shoff,) = struct.unpack_from("<Q", obj, 0x28)
        shentsize, shnum = struct.unpack_from("<HH", obj, 0x3A)
        if shentsize != 64 or shnum == 0:  # (0: more than 0xff00 sections, counted elsewhere)
            return None
        names: set[str] = set()
        undefined: set[str] = set()
        for i in range(shnum):
            base = shoff + i * shentsize
            if struct.unpack_from("<I", obj, base + 4)[0] != 2:  # SHT_SYMTAB
                continue
            offset, size = struct.unpack_from("<QQ", obj, base + 24)
            if struct.unpack_from("<Q", obj, base + 56)[0] != _ELF_SYM.itemsize:
                return None
            link_base = shoff + struct.unpack_from("<I", obj, base + 40)[0] * shentsize
            str_offset, str_size = struct.unpack_from("<QQ", obj, link_base + 24)
            strtab = obj[str_offset:str_offset + str_size]
            syms = np.frombuffer(obj, _ELF_SYM, size // _ELF_SYM.itemsize, offset)
            for name, info, section in zip(syms["name"].tolist(), syms["info"].tolist(), syms["shndx"].tolist(),
                                           strict=True):
                if section != 0 and info & 0xF not in (3, 4):  # (STT_SECTION, STT_FILE)
                    names.add(strtab[name:strtab.index(b"\0", name)].decode())
                elif section == 0 and name:
                    undefined.add(strtab[name:strtab.index(b"\0", name)].decode())
        return (names, undefined) if names else None
    except (struct.error, ValueError, UnicodeDecodeError):
        return None


def _elf_defined_symbols(obj) -> set[str] | None:
    """The symbols an ELF object file defines (see :func:`_elf_symbols`)."""
    symbols = _elf_symbols(obj)
    return None if symbols is None else symbols[0]


def _parse_bitcode_when_linked() -> None:
    """Load a cached library's machine code without parsing its bitcode.

    numba caches a compiled function as its object code and, beside it, its bitcode, for other
    functions compiled later that link it in. Its load parses that bitcode every time, to list
    the library's defined symbols: 0.18 s of the 0.39 s that a run's 11 functions take to load,
    and ~2,300 calls into LLVM to read their names. For srfm's own loads (see
    :func:`_load_without_refresh`) the defined symbols are read from the object file's symbol
    table instead (the same names: checked on every library of a run, and by the test suite),
    and the bitcode is parsed only if some function compiled later (a plug-in's law) links the
    library in. Any other object format, and every load outside srfm's, goes numba's way (a load
    nested in one of srfm's, such as numba's runtime, takes this path too).
    """
    from numba.core import codegen

    lib = codegen.CPUCodeLibrary
    unserialize = lib.__dict__.get("_unserialize")
    linking = lib.__dict__.get("_get_module_for_linking")
    if getattr(linking, "_srfm", False) or not isinstance(unserialize, classmethod) or linking is None or not all(
            hasattr(lib, name) for name in ("enable_object_caching", "_set_compiled_object", "_finalize_final_module")):
        return
    numba_unserialize = unserialize.__func__
    import llvmlite.binding as ll

    def _unserialize(cls, cg, state):
        name, kind, data = state
        engine = getattr(cg, "_engine", None)
        if not getattr(_LAZY, "on", False):
            return numba_unserialize(cls, cg, state)
        symbols = _elf_symbols(data[0]) if kind == "object" and isinstance(
            getattr(engine, "_defined_symbols", None), set) else None
        if symbols is None:
            _import_skipped()  # (symbols not read: numba's way whole, see _environment_without_import)
            return numba_unserialize(cls, cg, state)
        object_code, shared_bitcode = data
        defined, undefined = symbols
        if _NOT_IMPORTED and not all(_resolves(name, engine) for name in undefined):
            _import_skipped()  # (a symbol that a skipped module's import defines: see _environment_without_import)
        self = cg.create_library(name)
        assert isinstance(self, cls)
        self.enable_object_caching()
        self._set_compiled_object(object_code)
        self._srfm_bitcode = shared_bitcode
        self._finalize_final_module()
        engine._defined_symbols |= defined
        return self

    def _get_module_for_linking(self):
        bitcode = self.__dict__.get("_srfm_bitcode")
        if bitcode is not None:
            if self._shared_module is None:
                self._shared_module = ll.parse_bitcode(bitcode)
            del self.__dict__["_srfm_bitcode"]  # (kept until it parsed: a failure can be retried)
        return linking(self)

    _get_module_for_linking._srfm = True
    _unserialize._srfm = True
    lib._unserialize = classmethod(_unserialize)
    lib._get_module_for_linking = _get_module_for_linking


def runtime_cache_path(codegen, ir_text: str) -> Path:
    """Where :func:`_cached_runtime` keeps numba's runtime functions compiled from ``ir_text``
    (their IR, which numba's settings such as NUMBA_DEBUG_NRT change) for ``codegen``'s target
    (its triple, CPU and features) under this LLVM: any of these changed, another file."""
    import llvmlite.binding as ll

    from .. import compiled_cache_root

    key = hashlib.sha256(f"{codegen.magic_tuple()!r} {ll.llvm_version_info!r}\n{ir_text}".encode()).hexdigest()
    return compiled_cache_root() / "numba-runtime" / f"nrt-{key[:16]}.pickle"


def _cached_runtime() -> None:
    """Load numba's runtime functions (NRT: reference counts, the abort of an unresolved symbol)
    from srfm's cache instead of compiling them.

    numba compiles them from LLVM IR at the runtime's first initialisation in every process:
    63 ms measured here (4 ms of it building the IR), half of what loading a run's 11 cached
    functions cost otherwise. For srfm's own loads (see :func:`_load_without_refresh`) the IR is
    built as numba builds it, and the object code compiled from it is kept in the cache (as
    numba keeps any cached function's), under a name keyed on the IR, the target and LLVM, and
    loaded from there with its checksum checked. A file that does not read or load is compiled
    again and rewritten; every other initialisation of the runtime (a plug-in's law compiled
    first, a library caller's code) goes numba's way.
    """
    import pickle

    from numba.core.runtime import nrtdynmod

    compile_nrt = getattr(nrtdynmod, "compile_nrt_functions", None)
    if getattr(compile_nrt, "_srfm", False) or not callable(getattr(nrtdynmod, "create_nrt_module", None)):
        return

    def compile_nrt_functions(ctx):
        if not getattr(_LAZY, "on", False):
            return compile_nrt(ctx)
        codegen = ctx.codegen()
        ir_module, library = nrtdynmod.create_nrt_module(ctx)
        path = None
        with contextlib.suppress(Exception):  # none yet, unreadable, or not a kept runtime: compiled below
            path = runtime_cache_path(codegen, str(ir_module))
            digest, state = pickle.loads(path.read_bytes())
            if state[:2] == ("nrt", "object") and digest == hashlib.sha256(pickle.dumps(state[2])).hexdigest():
                # (what can raise here does before the object reaches the engine: the engine's
                # own failure to link an object ends the process, which the checksum guards)
                return codegen.unserialize_library(state)
        library.enable_object_caching()  # (as numba's compiler does for every function it caches)
        library.add_ir_module(ir_module)
        library.finalize()
        if path is not None:  # (written whole, then renamed: a reader never sees part of it)
            tmp = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                state = library.serialize_using_object_code()
                tmp.write_bytes(pickle.dumps((hashlib.sha256(pickle.dumps(state[2])).hexdigest(), state)))
                os.replace(tmp, path)
            except BaseException as exc:  # (keeping it is best-effort: the runtime is live already)
                with contextlib.suppress(OSError):
                    tmp.unlink(missing_ok=True)
                if not isinstance(exc, Exception):
                    raise
        return library

    compile_nrt_functions._srfm = True
    compile_nrt_functions.__doc__ = compile_nrt.__doc__
    nrtdynmod.compile_nrt_functions = compile_nrt_functions


_NOT_IMPORTED: set[str] = set()  # numba's modules whose import the lazy environments skipped
_RESOLVED: set[str] = set()  # undefined symbols of loaded objects found to resolve (~30 names, asked per library)
# numba's modules whose import gives LLVM symbols (the hash secret of compiled string hashing):
# their environments are rebuilt as numba rebuilds them, on every platform
_WITH_SYMBOLS = frozenset({"numba.cpython.hashing"})


def _resolves(name: str, engine) -> bool:
    """Whether LLVM resolves an object's undefined symbol ``name``: a library loaded already, a
    symbol registered with LLVM, or one of the process's."""
    if name in _RESOLVED or name in engine._defined_symbols:
        return True
    import llvmlite.binding as ll

    if ll.address_of_symbol(name):
        _RESOLVED.add(name)
        return True
    return False


def _import_skipped() -> None:
    """Import the modules whose import :func:`_environment_without_import` skipped, for what their
    import does besides defining their functions (the symbols a future numba module might give
    LLVM at its import, beyond those of :data:`_WITH_SYMBOLS`)."""
    import importlib

    for name in sorted(_NOT_IMPORTED):
        importlib.import_module(name)
    _NOT_IMPORTED.clear()


def _environment_without_import() -> None:
    """Rebuild a loaded function's environment without importing numba's module behind it.

    A compiled function's environment holds its constant Python objects and, as its globals, the
    dictionary of the module it was written in. numba's lowering implementations are such
    modules (``numba.np.arrayobj``, ``numba.np.linalg``, ``numba.cpython.unicode`` ...): loading
    a run's code rebuilds 243 distinct environments, 145 of them of 8 numba modules, and the
    rebuild imports each module for its dictionary: 0.15-0.17 s of the 0.33-0.36 s that the load took,
    paid by the first run of every process. Code compiled in nopython mode never reads those
    globals (only object mode's lowering does; the rest of numba reads only ``__name__``, to
    cache and pickle the environment), so for srfm's own loads (see :func:`_load_without_refresh`)
    the environment of a numba module not yet imported gets ``{"__name__": module}``, its
    constants as numba gives them. An imported module's dictionary is used as numba does; every
    load outside srfm's, and every compilation (which imports what it lowers with), goes
    numba's way. A module's import may also give LLVM symbols that the loaded machine code
    refers to: ``numba.cpython.hashing`` gives the hash secret of compiled string hashing, and
    its environments are rebuilt as numba does. For any other such module a future numba may
    have, a library whose undefined symbols (read off its ELF object with its defined ones) do
    not all resolve has the skipped modules imported before it is linked (none of a run's 12
    libraries has one: their 366 undefined symbols resolve), and so does every library whose
    symbols are not read that way (another object format: numba's own load then). Installed
    only with :func:`_parse_bitcode_when_linked`, which reads them.
    """
    from numba.core import codegen, environment

    rebuild = getattr(environment, "_rebuild_env", None)
    env_type = getattr(environment, "Environment", None)
    unserialize = codegen.CPUCodeLibrary.__dict__.get("_unserialize")
    if getattr(rebuild, "_srfm", False) or not callable(rebuild) or not isinstance(
            getattr(env_type, "_memo", None), weakref.WeakValueDictionary) or not getattr(
            getattr(unserialize, "__func__", None), "_srfm", False):
        return

    def _rebuild_env(modname, consts, env_name):
        if not (getattr(_LAZY, "on", False) and isinstance(modname, str) and modname.startswith("numba.")
                and modname not in sys.modules and modname not in _WITH_SYMBOLS):
            return rebuild(modname, consts, env_name)
        env = env_type._memo.get(env_name)
        if env is None:
            _NOT_IMPORTED.add(modname)
            env = env_type({"__name__": modname})
            env.consts[:] = consts
            env.env_name = env_name
            env_type._memo[env_name] = env
        return env

    _rebuild_env._srfm = True
    _rebuild_env.__doc__ = rebuild.__doc__
    # pickled by numba's name, as numba's own is: an environment that a compile saves in the cache
    # reads in any process, with or without srfm's load path
    _rebuild_env.__module__, _rebuild_env.__qualname__ = rebuild.__module__, rebuild.__qualname__
    environment._rebuild_env = _rebuild_env


def _array_typeof_without_numpy_ma() -> None:
    """Type an exact NumPy array without importing ``numpy.ma``.

    numba types every argument of a dispatcher's first call in Python, and its typing of an
    array first refuses a masked array: ``isinstance(val, np.ma.MaskedArray)``, which imports
    ``numpy.ma`` (40-60 ms: it builds the signatures of ~100 functions) in every process that
    calls compiled code. An array whose type is exactly ``np.ndarray`` is no masked array (a
    subclass), so for it the type is made here as numba makes it (its dtype, dimensions, layout
    and writability; a test holds the two to the same types); any other value, and an
    unsupported dtype (numba's own error), goes to numba's function.
    """
    from numba.core import errors, types
    from numba.core.typing.typeof import typeof_impl
    from numba.np import numpy_support

    numba_impl = typeof_impl.dispatch(np.ndarray)
    code = getattr(numba_impl, "__code__", None)
    if getattr(numba_impl, "_srfm", False) or code is None or not {
            "ma", "MaskedArray", "from_dtype", "map_layout", "Array"} <= set(code.co_names):
        return  # (not the function this stands in for)

    def _typeof_ndarray(val, c):
        if type(val) is not np.ndarray:
            return numba_impl(val, c)
        try:
            dtype = numpy_support.from_dtype(val.dtype)
        except errors.NumbaNotImplementedError:
            return numba_impl(val, c)
        return types.Array(dtype, val.ndim, numpy_support.map_layout(val), readonly=not val.flags.writeable)

    _typeof_ndarray._srfm = True
    _typeof_ndarray._numba = numba_impl
    typeof_impl.register(np.ndarray)(_typeof_ndarray)


_load_without_refresh()
_parse_bitcode_when_linked()
_cached_runtime()
_environment_without_import()
_array_typeof_without_numpy_ma()
