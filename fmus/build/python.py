"""Build USVPlant.fmu and USVController.fmu with pythonfmu.

    python -m fmus.build.python --out build/fmus

Layout inside each FMU's resources (pythonfmu loads the module named in slavemodule.txt):

    usvplant_<hash>_fmu.py       thin entry module: imports the slave class
    usvplant_<hash>/             package: runtime/ (guard.py, fmu_state.py, plant_fmu.py), models/usv_plant.py
                                 (the declaration)
    usvcontroller_<hash>/        package: runtime/ (guard.py, fmu_state.py, controller_fmu.py), models/usv_controller.py
                                 (the declaration), runtime/controller/ (the library)
    requirements.txt             for `pythonfmu deploy`

pythonfmu FMUs share one interpreter per process, so every module name carries the FMU's
name and a hash of the sources: two FMUs, or two builds of one FMU, never collide in
sys.modules, and nothing resolves to the source tree. Each FMU is checked with
`fmpy.validation.validate_fmu` after it is built; any problem fails the build.
"""
from __future__ import annotations

import argparse
import fcntl
import hashlib
import os
import shutil
import sys
import tempfile
import zipfile
from pathlib import Path

from fmpy.validation import validate_fmu
from pythonfmu import FmuBuilder

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
LIBRARY = REPO / "controller"
FMUS_DIR = HERE.parent  # FMUS names the files an FMU runs relative to it (runtime/, models/)

# Two reference-count bugs of pythonfmu 0.7's C wrapper (libpythonfmu-export.so) would free
# live objects; the generated entry module balances both (SAFE_PRELUDE, SAFE_FOOTER):
# - Every instantiation re-executes the entry module with the module's namespace as globals
#   and then releases one reference to that namespace it never took (Py_DECREF of the
#   borrowed PyModule_GetDict result). Each execution takes exactly that reference.
# - When a Python exception escapes a callback, the wrapper releases its references to the
#   instance, its class and its log queue and answers fmi2Fatal; fmi2FreeInstance releases
#   them again. Every callback of each Fmi2Slave subclass of the module is wrapped so that an
#   exception escaping to the wrapper first takes the three references the second release
#   consumes (only the outermost callback pins, so once per exception). A host that follows
#   FMI 2.0 (no call after fmi2Fatal) leaks the instance, which is harmless.
# `_fmu_state_to_bytes`/`_fmu_state_from_bytes` are called on the class with no instance to
# pin: they must not raise (fmus/runtime/guard.py keeps them total). Our own FMUs let no exception
# escape at all (fmus/runtime/guard.py); the pinning stays for FMUs built on Fmi2Slave directly.
# A third bug reads and writes freed heap memory at process exit: the binary keeps its
# interpreter state in a namespace-scope std::shared_ptr, which C++ static destruction frees
# (from exit's handler list) before the library destructor `finalizePythonInterpreter`
# (run by _dl_fini) resets it again; valgrind shows the invalid read, and with the freed
# block reused glibc aborts ("corrupted double-linked list"). Every instantiation runs that
# reset itself from an exit handler registered after the library's static destructor, so it
# runs first, while the shared_ptr is alive; the later call then finds it empty. The library
# is pinned (RTLD_NODELETE) so that the handler's code stays mapped.
SAFE_PRELUDE = '''
import ctypes as _ctypes
import functools as _functools

_ctypes.pythonapi.Py_IncRef(_ctypes.py_object(globals()))  # balances pythonfmu 0.7's extra release
_EXIT_RELEASED = globals().get("_EXIT_RELEASED", set())  # binaries whose exit reset is registered


def _release_at_exit(resources):
    """Register, once per loaded FMU binary of this FMU, its `finalizePythonInterpreter` as an
    exit handler (fmus/build/python.py explains why); a binary not loaded from here is left alone."""
    import glob
    import os
    import sys
    if not (resources and sys.platform.startswith("linux")):
        return
    for path in glob.glob(os.path.join(resources, os.pardir, "binaries", "linux64", "*.so")):
        path = os.path.realpath(path)
        if path in _EXIT_RELEASED:
            continue
        try:
            library = _ctypes.CDLL(path, mode=os.RTLD_NOLOAD | os.RTLD_NODELETE)
            reset = _ctypes.cast(library.finalizePythonInterpreter, _ctypes.c_void_p)
        except (OSError, AttributeError):  # not loaded (another copy runs us), or not pythonfmu's
            continue
        libc = _ctypes.CDLL(None)
        libc.__cxa_atexit.argtypes = (_ctypes.c_void_p, _ctypes.c_void_p, _ctypes.c_void_p)
        if libc.__cxa_atexit(reset, None, None) == 0:
            _EXIT_RELEASED.add(path)


def _releasing_at_exit(init):
    """`__init__` that also registers the exit reset for the instance's binary."""
    @_functools.wraps(init)
    def __init__(self, *args, **kwargs):
        init(self, *args, **kwargs)
        try:
            _release_at_exit(kwargs.get("resources"))
        except Exception:  # best effort: without it the process may still abort at exit
            pass
    __init__._releases_at_exit = True
    return __init__

_CALLBACKS = ("setup_experiment", "enter_initialization_mode", "exit_initialization_mode", "do_step",
              "terminate", "get_real", "get_integer", "get_boolean", "get_string", "set_real",
              "set_integer", "set_boolean", "set_string", "_get_fmu_state", "_set_fmu_state")


def _pin_on_raise(method):
    """`method` that, when an exception escapes it to the C wrapper (the outermost callback
    of this instance), first takes the references pythonfmu 0.7 releases twice."""
    @_functools.wraps(method)
    def callback(self, *args):
        state = self.__dict__
        outermost = not state.get("_pythonfmu_in_callback", False)
        state["_pythonfmu_in_callback"] = True
        try:
            return method(self, *args)
        except BaseException:
            if outermost:
                for obj in (self, type(self), self.log_queue):
                    _ctypes.pythonapi.Py_IncRef(_ctypes.py_object(obj))
            raise
        finally:
            if outermost:
                state["_pythonfmu_in_callback"] = False
    callback._pins_on_raise = True
    return callback


def _guard_slaves(namespace):
    """Wrap the callbacks and `__init__` of every Fmi2Slave subclass in `namespace` (once per class)."""
    from pythonfmu import Fmi2Slave
    for cls in list(namespace.values()):
        if isinstance(cls, type) and issubclass(cls, Fmi2Slave) and cls is not Fmi2Slave:
            for name in _CALLBACKS:
                method = getattr(cls, name)
                if not getattr(method, "_pins_on_raise", False):
                    setattr(cls, name, _pin_on_raise(method))
            if not getattr(cls.__init__, "_releases_at_exit", False):
                cls.__init__ = _releasing_at_exit(cls.__init__)
'''
SAFE_FOOTER = "\n_guard_slaves(locals())  # after every class of the module is defined\n"


def entry_module_source(body: str, docstring: str = "pythonfmu FMU entry module (generated by fmus/build/python.py).") -> str:
    """Source of a pythonfmu 0.7 entry module: `body` (which defines or imports the Fmi2Slave
    subclass) between SAFE_PRELUDE and SAFE_FOOTER, so that neither refcount bug can free live
    objects. Use it for every FMU built with pythonfmu in this project, also in tests."""
    return f'"""{docstring}"""\n' + SAFE_PRELUDE + "\n" + body.strip("\n") + "\n" + SAFE_FOOTER


FMUS = {
    # model identifier: (package prefix, slave module, files of fmus/ as the FMU holds them, carries the library)
    "USVPlant": ("usvplant", "runtime.plant_fmu",
                 ["runtime/guard.py", "runtime/fmu_state.py", "runtime/plant_fmu.py", "models/usv_plant.py"], False),
    "USVController": ("usvcontroller", "runtime.controller_fmu",
                      ["runtime/guard.py", "runtime/fmu_state.py", "runtime/controller_fmu.py", "models/usv_controller.py"], True),
}
# resources/requirements.txt, for `pythonfmu deploy`: what the FMU's code imports beyond the
# standard library and pythonfmu (the plant: nothing; the controller: its library's imports)
REQUIREMENTS = {False: [], True: ["numpy>=1.26", "scipy>=1.11", "osqp>=1.0,<2"]}


def source_hash(name: str) -> str:
    """First 10 hex digits of the SHA-256 of the sources that go into FMU `name`."""
    _, _, files, with_library = FMUS[name]
    paths = [Path(__file__).resolve(), *(FMUS_DIR / f for f in files), *(sorted(LIBRARY.glob("*.py")) if with_library else [])]
    digest = hashlib.sha256()
    for path in paths:
        digest.update(path.relative_to(REPO).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:10]


def build_one(name: str, out: Path) -> Path:
    """Build out/<name>.fmu and return its path; raises RuntimeError if fmpy finds problems."""
    prefix, module, files, with_library = FMUS[name]
    digest = source_hash(name)
    package = f"{prefix}_{digest}"
    with tempfile.TemporaryDirectory(prefix=f"{prefix}_build_") as tmp:
        stage = Path(tmp)
        pkg = stage / package
        pkg.mkdir()
        (pkg / "__init__.py").write_text(f'"""{name} FMU implementation (copied by fmus/build/python.py)."""\n')
        for file in files:  # a file in a folder of fmus/ goes to the same folder, a subpackage
            (pkg / file).parent.mkdir(exist_ok=True)
            if not (pkg / file).parent.joinpath("__init__.py").exists():
                shutil.copy2((FMUS_DIR / file).parent / "__init__.py", (pkg / file).parent / "__init__.py")
            shutil.copy2(FMUS_DIR / file, pkg / file)
        if with_library:
            if not (LIBRARY / "tracking.py").exists():
                raise RuntimeError(f"{LIBRARY.relative_to(REPO)}/tracking.py is missing: the controller "
                                   "FMU needs the controller library")
            shutil.copytree(LIBRARY, pkg / "runtime" / "controller", ignore=shutil.ignore_patterns("__pycache__"))
        requirements = stage / "requirements.txt"
        requirements.write_text("".join(f"{r}\n" for r in REQUIREMENTS[with_library]))
        entry = stage / f"{package}_fmu.py"
        entry.write_text(entry_module_source(f"from {package}.{module} import {name}\n",
                                             f"{name} FMU entry module (generated by fmus/build/python.py)."))
        sys.path.insert(0, str(stage))
        try:
            fmu = FmuBuilder.build_FMU(entry, dest=stage / f"{name}.fmu", project_files=[pkg, requirements],
                                       canGetAndSetFMUstate=True, canSerializeFMUstate=True)
        finally:
            sys.path.remove(str(stage))
        problems = validate_fmu(str(fmu))
        if problems:
            raise RuntimeError(f"{name}.fmu fails fmpy validation:\n" + "\n".join(problems))
        binary = f"binaries/linux64/{name}.so"  # fmpy's validation does not look for it
        with zipfile.ZipFile(fmu) as archive:
            if binary not in archive.namelist():
                raise RuntimeError(f"{name}.fmu was built without {binary} (pythonfmu's binaries missing "
                                   "from its package?): reinstall pythonfmu (make venv) and build again")
        target = out / f"{name}.fmu"
        shutil.copy2(fmu, target.with_suffix(".fmu.part"))
        os.replace(target.with_suffix(".fmu.part"), target)  # readers never see half an FMU
    return target


def is_current(fmu: Path, digest: str) -> bool:
    """True if `fmu` exists and was built from sources with hash `digest` (see source_hash)."""
    try:
        with zipfile.ZipFile(fmu) as archive:
            module = archive.read("resources/slavemodule.txt").decode().strip()
    except (OSError, KeyError, zipfile.BadZipFile):
        return False
    return module.endswith(f"_{digest}_fmu")


def ensure_built(out: Path, names=tuple(FMUS)) -> dict[str, Path]:
    """Build the FMUs `names` into `out` unless they are current; {name: path}.

    Safe to call from several processes at once (pytest-xdist workers): a file lock in
    `out` serialises the builds.
    """
    out.mkdir(parents=True, exist_ok=True)
    with open(out / ".build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        for name in names:
            if not is_current(out / f"{name}.fmu", source_hash(name)):
                build_one(name, out)
    return {name: out / f"{name}.fmu" for name in names}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="directory for the .fmu files")
    parser.add_argument("--only", choices=sorted(FMUS), nargs="*", help="build only these FMUs")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.only or FMUS:
        print(f"built {build_one(name, args.out)}")
    return 0



if __name__ == "__main__":
    sys.exit(main())
