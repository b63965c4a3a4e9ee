"""Sources and compilation of the native USVController's core (C, fmus/c/models/USVController/).

The model directory holds the controller in C (usvc.h: pure C, no FMI) and its FMI hooks
(usv_controller.c, for fmus/build/native.py). Around them come OSQP's C sources as the
installed osqp package ships them (osqp/codegen/codegen_src: nothing is downloaded) and the
parameter table generated from the declaration (fmus/build/controller_table.py); all are staged flat,
as in the FMU's sources/.

OSQP is compiled in its full mode (osqp_setup allocates): every controller instance sets its
solvers up at initialisation and afterwards only updates them in place, so instances never
share a workspace (the generated embedded code would keep one in static globals). The package
lacks two files of that mode, SuiteSparse's AMD ordering and solution polishing; the model's
osqp/ directory supplies a minimum-degree ordering and a polish() that refuses (polishing is
never enabled).

`shared_library` compiles the core alone (no FMI) for the tests and benchmarks, which drive it
through `Core` (ctypes).
"""
from __future__ import annotations

import ctypes
import fcntl
import hashlib
import importlib.util
import os
import shutil
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from . import controller_table

HERE = Path(__file__).resolve().parent
MODEL_DIR = HERE.parent / "c" / "models" / "USVController"
FMU_HOOKS = "usv_controller.c"  # the model's FMI hooks: not part of the core
# -ffp-contract=off: no fused multiply-add, so that every platform rounds alike
CFLAGS = ["-std=c99", "-O2", "-fPIC", "-ffp-contract=off"]
WARNINGS = ["-Wall", "-Wextra", "-Werror"]  # our code; OSQP's own sources are compiled as they come
THIRD_PARTY_FLAGS = ["-w"]


def osqp_sources() -> Path:
    """The OSQP C sources the installed osqp package ships (its codegen_src directory)."""
    spec = importlib.util.find_spec("osqp")
    if spec is None or spec.origin is None:
        raise RuntimeError("the osqp package is not installed; run `make venv`")
    root = Path(spec.origin).parent / "codegen" / "codegen_src"
    if not (root / "src" / "osqp_api.c").is_file():
        raise RuntimeError(f"{root} holds no OSQP sources; osqp >= 1.0 ships them (pyproject.toml pins it)")
    return root


def osqp_files() -> dict[str, bytes]:
    """OSQP's sources and headers from the package, flat, and the model's osqp/ supplements."""
    root = osqp_sources()
    paths = sorted((root / "src").glob("*.c")) + sorted((root / "inc").rglob("*.h"))
    files = {p.name: p.read_bytes() for p in paths}
    files.update({p.name: p.read_bytes() for p in sorted((MODEL_DIR / "osqp").iterdir()) if p.suffix in (".c", ".h")})
    return files


def third_party() -> frozenset[str]:
    """Names of the C files that come from the osqp package (compiled without our -Werror)."""
    return frozenset(p.name for p in (osqp_sources() / "src").glob("*.c"))


def core_files() -> dict[str, bytes]:
    """{name: content} of every file of the core: the model directory without its FMI hooks,
    OSQP, and the generated parameter table."""
    files = {p.name: p.read_bytes() for p in sorted(MODEL_DIR.iterdir())
             if p.suffix in (".c", ".h") and p.name != FMU_HOOKS}
    files.update(osqp_files())
    files.update({name: text.encode() for name, text in controller_table.c_files().items()})
    return files


def compile_objects(files: dict[str, bytes], root: Path, cc: str = "cc", extra: tuple[str, ...] = ()) -> list[Path]:
    """Write `files` flat into root/src and compile each C file into root/obj (in parallel)."""
    src, obj = root / "src", root / "obj"
    for directory in (src, obj):
        directory.mkdir(parents=True, exist_ok=True)
    for name, content in files.items():
        (src / name).write_bytes(content)
    relaxed = third_party()
    jobs = []
    for name in sorted(n for n in files if n.endswith(".c")):
        flags = THIRD_PARTY_FLAGS if name in relaxed else WARNINGS
        target = obj / f"{name[:-2]}.o"
        jobs.append((target, [cc, *CFLAGS, *flags, *extra, f"-I{src}", "-c", str(src / name), "-o", str(target)]))
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        list(pool.map(_run, [command for _, command in jobs]))
    return [target for target, _ in jobs]


def shared_library(dest: Path, cc: str = "cc") -> Path:
    """Compile the controller core into dest/libusvc.so (for tests, benchmarks and native hosts)."""
    objects = compile_objects(core_files(), dest, cc)
    library = dest / "libusvc.so"
    _run([cc, "-shared", "-o", str(library), *map(str, objects), "-lm"])
    return library


def _run(command: list[str]) -> None:
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"{command[0]} failed:\n{' '.join(command)}\n{result.stderr}")


def source_hash() -> str:
    """First 10 hex digits of the SHA-256 of everything a build of the core depends on."""
    digest = hashlib.sha256()
    repo = HERE.parents[1]
    for path in sorted((repo / "controller").glob("*.py")) + [HERE.parent / n for n in (
            "runtime/guard.py", "runtime/controller_fmu.py", "build/controller_table.py", "build/controller_core.py", "models/usv_controller.py")]:
        digest.update(path.relative_to(repo).as_posix().encode() + b"\0" + path.read_bytes())
    for name, content in sorted(core_files().items()):
        digest.update(name.encode() + b"\0" + content)
    return digest.hexdigest()[:10]


def ensure_shared_library(out: Path) -> Path:
    """out/<hash>/libusvc.so, built unless current; safe from several processes at once."""
    out.mkdir(parents=True, exist_ok=True)
    target = out / source_hash()
    with open(out / ".build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (target / "libusvc.so").is_file():
            shutil.rmtree(target, ignore_errors=True)
            shared_library(target)
    return target / "libusvc.so"


# -- ctypes binding of the core (tests, benchmarks) ----------------------------------------------
class _Variable(ctypes.Structure):
    _fields_ = [("name", ctypes.c_char_p), ("value_reference", ctypes.c_uint), ("type", ctypes.c_int),
                ("causality", ctypes.c_int), ("variability", ctypes.c_char_p), ("unit", ctypes.c_char_p),
                ("description", ctypes.c_char_p), ("start", ctypes.c_double), ("start_string", ctypes.c_char_p),
                ("offset", ctypes.c_size_t)]


class _Output(ctypes.Structure):
    _fields_ = [("tau", ctypes.c_double * 2), ("reference", ctypes.c_double * 6),
                ("disturbance_estimate", ctypes.c_double * 3), ("qp_status", ctypes.c_int),
                ("qp_status_text", ctypes.c_char_p), ("solve_time", ctypes.c_double),
                ("state_bounds_active", ctypes.c_int), ("wave_frequency", ctypes.c_double),
                ("sway_weight", ctypes.c_double), ("wave_weight", ctypes.c_double),
                ("sway_ratio", ctypes.c_double), ("wave_ratio", ctypes.c_double)]


REAL, INTEGER, BOOLEAN, STRING, ENUMERATION = range(5)
PARAMETER = 0


class CoreError(RuntimeError):
    """A parameter or input the C controller refused; the message is the controller's."""


class Core:
    """The C controller core loaded from a shared library built by `shared_library`."""

    def __init__(self, library: Path):
        lib = self.lib = ctypes.CDLL(str(library))
        n = ctypes.c_size_t.in_dll(lib, "usvc_n_variables").value
        table = (_Variable * n).in_dll(lib, "usvc_variables")
        self.variables = {v.name.decode(): v for v in table}
        self.parameters_size = ctypes.c_size_t.in_dll(lib, "usvc_parameters_size").value
        lib.usvc_create.restype = ctypes.c_void_p
        lib.usvc_create.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_double), ctypes.c_double,
                                    ctypes.c_char_p, ctypes.c_size_t]
        lib.usvc_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.POINTER(ctypes.c_double),
                                  ctypes.POINTER(_Output), ctypes.c_char_p, ctypes.c_size_t]
        lib.usvc_free.argtypes = [ctypes.c_void_p]
        lib.usvc_reset.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_double), ctypes.c_double,
                                   ctypes.c_char_p, ctypes.c_size_t]
        lib.usvc_state_size.restype = ctypes.c_size_t
        lib.usvc_state_size.argtypes = [ctypes.c_void_p]
        lib.usvc_state_save.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_double)]
        lib.usvc_state_load.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_double), ctypes.c_size_t,
                                        ctypes.c_char_p, ctypes.c_size_t]
        lib.usvc_terminal_counts.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_long)]
        lib.usvc_parameters_default.argtypes = [ctypes.c_void_p]

    def controller(self, parameters: dict, chi0, t0: float = 0.0) -> "CoreController":
        """A controller with the FMU parameters `parameters` (name: value, an Enumeration's by item name or
        value; others at their defaults)."""
        buffer = ctypes.create_string_buffer(self.parameters_size)
        self.lib.usvc_parameters_default(buffer)
        keep = []  # string buffers referenced by the structure until usvc_create returns
        for name, value in parameters.items():
            v = self.variables.get(name)
            if v is None or v.causality != PARAMETER:
                raise KeyError(f"{name!r} is not a parameter of the controller")
            at = ctypes.addressof(buffer) + v.offset
            if v.type == REAL:
                ctypes.c_double.from_address(at).value = float(value)
            elif v.type in (INTEGER, BOOLEAN, ENUMERATION):
                if v.type == ENUMERATION and isinstance(value, str):  # an item's name
                    value = controller_table.choices()[name][1][value]
                ctypes.c_int.from_address(at).value = int(value)
            else:
                keep.append(ctypes.create_string_buffer(str(value).encode()))
                ctypes.c_char_p.from_address(at).value = None
                ctypes.c_void_p.from_address(at).value = ctypes.addressof(keep[-1])
        message = ctypes.create_string_buffer(1024)
        chi = (ctypes.c_double * 6)(*map(float, chi0))
        handle = self.lib.usvc_create(buffer, chi, float(t0), message, len(message))
        if not handle:
            raise CoreError(message.value.decode())
        return CoreController(self, handle)


class CoreController:
    """One C controller instance (usvc.h); `step` mirrors TrackingController.step."""

    def __init__(self, core: Core, handle: int):
        self.core, self.handle = core, handle
        self._out, self._message = _Output(), ctypes.create_string_buffer(1024)

    def step(self, t: float, chi) -> _Output:
        """The sample at t (s) from the measured state chi (6); the output structure is reused."""
        state = (ctypes.c_double * 6)(*map(float, chi))
        if self.core.lib.usvc_step(self.handle, float(t), state, ctypes.byref(self._out), self._message,
                                   len(self._message)) != 0:
            raise CoreError(self._message.value.decode())
        return self._out

    def reset(self, chi0, t0: float) -> None:
        """Back to a new controller's state, started from chi0 (6) at t0 (s)."""
        state = (ctypes.c_double * 6)(*map(float, chi0))
        if self.core.lib.usvc_reset(self.handle, state, float(t0), self._message, len(self._message)) != 0:
            raise CoreError(self._message.value.decode())

    def get_state(self) -> list[float]:
        n = self.core.lib.usvc_state_size(self.handle)
        buffer = (ctypes.c_double * n)()
        self.core.lib.usvc_state_save(self.handle, buffer)
        return list(buffer)

    def set_state(self, state) -> None:
        buffer = (ctypes.c_double * len(state))(*state)
        if self.core.lib.usvc_state_load(self.handle, buffer, len(state), self._message, len(self._message)) != 0:
            raise CoreError(self._message.value.decode())

    def terminal_counts(self) -> tuple[int, int, int]:
        counts = (ctypes.c_long * 3)()
        self.core.lib.usvc_terminal_counts(self.handle, counts)
        return tuple(counts)

    def close(self) -> None:
        if self.handle:
            self.core.lib.usvc_free(self.handle)
            self.handle = None

    def __del__(self):
        self.close()

