"""Build the native (C) FMUs: FMI 2.0 and FMI 3.0, co-simulation and model exchange in one file.

    python -m fmus.build.native --out build/fmus/native      # -> fmi2/<Model>.fmu, fmi3/<Model>.fmu

Every model of MODELS has its ModelSpec in fmus/build/native_models/<name>.py and its C
sources in fmus/c/models/<Name>/ (see fmus/c/fmu/model.h). For each FMI version the build
generates the variable table, the range validator and the model description, gathers the generic layer
(fmus/c/fmu/), the model's sources and fmpy's FMI headers flat into the FMU's
sources/ (with buildDescription.xml for FMI 3.0), compiles that directory with the system C
compiler into binaries/<platform>/<Name>.so (C99, -O2 -Wall -Wextra -Werror, only the FMI
functions exported, linked against libc and libm only), and checks the FMU with
`fmpy.validation.validate_fmu`; any problem fails the build. Where a cross compiler of
CROSS_COMPILERS is installed (aarch64-linux-gnu-gcc: Debian's crossbuild-essential-arm64), the
same sources are also compiled for its platform into the same FMU (binaries/aarch64-linux/).
"""
from __future__ import annotations

import argparse
import fcntl
import hashlib
import importlib
import importlib.util
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import fmpy
from fmpy.validation import validate_fmu

from fmus.build import generate
from fmus.build.spec import ModelSpec

HERE = Path(__file__).resolve().parent
C_SOURCES = HERE.parent / "c"  # fmu/: the generic FMI layer; models/<Name>/: each model's C
FMI_HEADERS = Path(fmpy.__file__).parent / "c-code"
GENERIC = ("model.h", "fmu_table.h", "fmu_core.h", "fmu_core.c", "integrator.c")
VERSION_FILES = {
    2: ("fmi2.c", "fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
    3: ("fmi3.c", "fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h"),
}
# -ffp-contract=off: no fused multiply-add, so that every platform rounds as x86-64 does
CODEGEN = ("-std=c99", "-O2", "-fPIC", "-fvisibility=hidden", "-ffp-contract=off")
CFLAGS = (*CODEGEN, "-Wall", "-Wextra", "-Werror", "-shared", "-Wl,--no-undefined", "-Wl,--as-needed")
THIRD_PARTY_FLAGS = (*CODEGEN, "-w")  # a model's third-party sources compile as they come
LIBS = ("-lm",)


@dataclass(frozen=True)
class NativeModel:
    """A native model: its spec module, which defines MODEL = ModelSpec(...)
    (fmus/build/native_models/<name>.py), and its C files (fmus/c/models/<Name>/); with
    `where`, a directory holding both (model.py and the C files). model.py may also define
    `extra_sources()` -> {file name: bytes} (generated files, third-party code) for sources/,
    and THIRD_PARTY, the names of those C files that are compiled without -Werror."""

    name: str
    where: Path | None = None

    @property
    def directory(self) -> Path:
        return self.where or C_SOURCES / "models" / self.name

    def module(self):
        if self.where is None:
            return importlib.import_module(f"fmus.build.native_models.{self.name.lower()}")
        loader = importlib.util.spec_from_file_location(f"_native_model_{self.name}", self.directory / "model.py")
        module = importlib.util.module_from_spec(loader)
        loader.loader.exec_module(module)
        return module

    def spec(self) -> ModelSpec:
        return self.module().MODEL

    def sources(self) -> list[Path]:
        return sorted(p for p in self.directory.iterdir() if p.suffix in (".c", ".h"))

    def extra_sources(self) -> dict[str, bytes]:
        extra = getattr(self.module(), "extra_sources", None)
        return extra() if extra else {}

    def third_party(self) -> frozenset[str]:
        return frozenset(getattr(self.module(), "THIRD_PARTY", ()))


MODELS = (NativeModel("USVPlant"), NativeModel("USVPlantHiFi"), NativeModel("USVController"))
BY_NAME = {m.name: m for m in MODELS}


def platform_directory(fmi_version: int) -> str:
    """binaries/<this> of the machine that builds (Linux only)."""
    machine = {"x86_64": "x86_64", "amd64": "x86_64", "aarch64": "aarch64", "arm64": "aarch64"}.get(platform.machine())
    if sys.platform != "linux" or machine is None:
        raise RuntimeError(f"native FMUs are built on Linux x86_64/aarch64 only, not {sys.platform} {platform.machine()}")
    if fmi_version == 2:
        return {"x86_64": "linux64", "aarch64": "aarch64-linux"}[machine]
    return f"{machine}-linux"


def _files(model: NativeModel, fmi_version: int) -> dict[str, bytes]:
    """{file name in sources/: content} apart from the generated files."""
    files = {name: (C_SOURCES / "fmu" / name).read_bytes() for name in GENERIC}
    for name in VERSION_FILES[fmi_version]:
        where = C_SOURCES / "fmu" if name.endswith(".c") else FMI_HEADERS
        files[name] = (where / name).read_bytes()
    for path in model.sources():
        if path.name in files:
            raise RuntimeError(f"{path}: a model file may not be named like a file of the generic layer")
        files[path.name] = path.read_bytes()
    for name, content in model.extra_sources().items():
        if name in files:
            raise RuntimeError(f"{model.name}: extra source {name} clashes with a file of the model or the generic layer")
        files[name] = content
    return files


def sources(model: NativeModel, fmi_version: int) -> tuple[ModelSpec, dict[str, bytes], str]:
    """The spec, every file of sources/ (generated ones included), and the model token."""
    spec = model.spec()
    files = _files(model, fmi_version)
    table, limits = generate.c_table(spec), generate.c_limits(spec)
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(name.encode() + b"\0" + files[name] + b"\0")
    digest.update(generate.c_header(spec, "").encode() + table.encode() + limits.encode())
    digest.update(generate.model_description_fmi2(spec, "", []).encode())
    token = generate.token(spec, fmi_version, digest.hexdigest())
    files["model_variables.h"] = generate.c_header(spec, token).encode()
    files["model_variables.c"] = table.encode()
    files["model_limits.c"] = limits.encode()
    return spec, files, token


def compiler() -> str:
    return os.environ.get("CC", "cc")


# Cross compilers (Debian's crossbuild-essential-<arch>; .ci/run installs them): each one found
# adds its platform's binary to every FMU, next to the build machine's.
CROSS_COMPILERS = {"aarch64-linux": "aarch64-linux-gnu-gcc"}


def cross_targets() -> dict[str, str]:
    """{binaries/ platform directory: compiler} of the cross compilers installed here, other than
    the build machine's own platform."""
    own = {platform_directory(2), platform_directory(3)}
    return {where: cc for where, cc in CROSS_COMPILERS.items() if where not in own and shutil.which(cc)}


def build_one(model: NativeModel, fmi_version: int, out: Path) -> Path:
    """Build out/fmi<version>/<name>.fmu and return its path; RuntimeError on any problem."""
    spec, files, token = sources(model, fmi_version)
    names = sorted(files)
    if fmi_version == 2:
        description = generate.model_description_fmi2(spec, token, names)
    else:
        description = generate.model_description_fmi3(spec, token)
        files["buildDescription.xml"] = generate.build_description(spec, names).encode()
    target = out / f"fmi{fmi_version}" / f"{model.name}.fmu"
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"{model.name}_fmi{fmi_version}_") as tmp:
        stage = Path(tmp) / "fmu"
        (stage / "sources").mkdir(parents=True)
        for name, content in files.items():
            (stage / "sources" / name).write_bytes(content)
        (stage / "modelDescription.xml").write_text(description)
        targets = {platform_directory(fmi_version): compiler(), **cross_targets()}
        for where, cc in targets.items():
            binary = stage / "binaries" / where / f"{model.name}.so"
            binary.parent.mkdir(parents=True)
            _link(cc, model, fmi_version, stage / "sources", names, binary, Path(tmp) / where)
        fmu = Path(tmp) / f"{model.name}.fmu"
        with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as archive:
            for path in sorted(stage.rglob("*")):
                if path.is_file():
                    archive.write(path, path.relative_to(stage).as_posix())
        problems = validate_fmu(str(fmu))
        if problems:
            raise RuntimeError(f"{model.name}.fmu (FMI {fmi_version}) fails fmpy validation:\n" + "\n".join(problems))
        part = target.with_suffix(".fmu.part")
        shutil.copy2(fmu, part)
        os.replace(part, target)  # readers never see half an FMU
    return target


def _link(cc: str, model: NativeModel, fmi_version: int, sources_dir: Path, names: list[str], binary: Path,
          scratch: Path) -> None:
    """Compile sources/ with `cc` into `binary`: the model's third-party C files first (in parallel,
    without -Werror), then ours, linked against libm."""
    third_party = model.third_party()
    scratch.mkdir(parents=True, exist_ok=True)
    jobs = [(name, str(scratch / f"{name[:-2]}.o")) for name in names if name.endswith(".c") and name in third_party]
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        list(pool.map(lambda job: _compile([cc, *THIRD_PARTY_FLAGS, "-I", str(sources_dir), "-c",
                                            str(sources_dir / job[0]), "-o", job[1]], model, fmi_version), jobs))
    _compile([cc, *CFLAGS, "-I", str(sources_dir), "-o", str(binary),
              *(str(sources_dir / n) for n in names if n.endswith(".c") and n not in third_party),
              *(obj for _, obj in jobs), *LIBS], model, fmi_version)


def _compile(command: list[str], model: NativeModel, fmi_version: int) -> None:
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"compiling {model.name} (FMI {fmi_version}) failed:\n{' '.join(command)}\n"
                           f"{result.stdout}{result.stderr}")


def is_current(fmu: Path, token: str) -> bool:
    """True if `fmu` exists, was built from the current sources (its token is `token`) and holds
    a binary for every cross compiler installed here."""
    try:
        with zipfile.ZipFile(fmu) as archive:
            names = set(archive.namelist())
            return token in archive.read("modelDescription.xml").decode() and all(
                f"binaries/{where}/{fmu.stem}.so" in names for where in cross_targets())
    except (OSError, KeyError, zipfile.BadZipFile):
        return False


def ensure_built(out: Path, names=tuple(BY_NAME), versions=(2, 3)) -> dict[tuple[str, int], Path]:
    """Build the native FMUs `names` x `versions` into out/fmi<v>/ unless current;
    {(name, version): path}. Safe from several processes at once (a file lock)."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    with open(out / ".build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        for name in names:
            for version in versions:
                path = out / f"fmi{version}" / f"{name}.fmu"
                if not is_current(path, sources(BY_NAME[name], version)[2]):
                    build_one(BY_NAME[name], version, out)
                paths[name, version] = path
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="directory for fmi2/ and fmi3/")
    parser.add_argument("--only", choices=sorted(BY_NAME), nargs="*", help="build only these models")
    args = parser.parse_args(argv)
    try:
        for name in args.only or BY_NAME:
            for version in (2, 3):
                print(f"built {build_one(BY_NAME[name], version, args.out)}")
    except RuntimeError as exc:
        print(f"fmus.build.native: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
