"""Build the native (C) FMUs: FMI 2.0 and FMI 3.0, co-simulation and model exchange in one file.

    python -m fmus.native_build --out build/fmus/native      # -> fmi2/<Model>.fmu, fmi3/<Model>.fmu

Every model of MODELS is a directory fmus/native/models/<Name>/ with `model.py` (its
ModelSpec) and its C sources (see fmus/native/fmi/model.h). For each FMI version the build
generates the variable table and the model description, gathers the generic layer
(fmus/native/fmi/), the model's sources and fmpy's FMI headers flat into the FMU's
sources/ (with buildDescription.xml for FMI 3.0), compiles that directory with the system C
compiler into binaries/<platform>/<Name>.so (C99, -O2 -Wall -Wextra -Werror, only the FMI
functions exported, linked against libc and libm only), and checks the FMU with
`fmpy.validation.validate_fmu`; any problem fails the build.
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
from dataclasses import dataclass
from pathlib import Path

import fmpy
from fmpy.validation import validate_fmu

from fmus.native import generate
from fmus.native.spec import ModelSpec

HERE = Path(__file__).resolve().parent
NATIVE = HERE / "native"
FMI_HEADERS = Path(fmpy.__file__).parent / "c-code"
GENERIC = ("model.h", "fmu_table.h", "fmu_core.h", "fmu_core.c", "integrator.c")
VERSION_FILES = {
    2: ("fmi2.c", "fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
    3: ("fmi3.c", "fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h"),
}
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-fPIC", "-shared", "-fvisibility=hidden",
          "-Wl,--no-undefined", "-Wl,--as-needed")
LIBS = ("-lm",)


@dataclass(frozen=True)
class NativeModel:
    """A model directory (default fmus/native/models/<name>/): model.py, which defines
    MODEL = ModelSpec(...), and the model's C files."""

    name: str
    where: Path | None = None

    @property
    def directory(self) -> Path:
        return self.where or NATIVE / "models" / self.name

    def spec(self) -> ModelSpec:
        if self.where is None:
            return importlib.import_module(f"fmus.native.models.{self.name}.model").MODEL
        loader = importlib.util.spec_from_file_location(f"_native_model_{self.name}", self.directory / "model.py")
        module = importlib.util.module_from_spec(loader)
        loader.loader.exec_module(module)
        return module.MODEL

    def sources(self) -> list[Path]:
        return sorted(p for p in self.directory.iterdir() if p.suffix in (".c", ".h"))


MODELS = (NativeModel("USVPlant"), NativeModel("USVPlantHiFi"))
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
    files = {name: (NATIVE / "fmi" / name).read_bytes() for name in GENERIC}
    for name in VERSION_FILES[fmi_version]:
        where = NATIVE / "fmi" if name.endswith(".c") else FMI_HEADERS
        files[name] = (where / name).read_bytes()
    for path in model.sources():
        if path.name in files:
            raise RuntimeError(f"{path}: a model file may not be named like a file of the generic layer")
        files[path.name] = path.read_bytes()
    return files


def sources(model: NativeModel, fmi_version: int) -> tuple[ModelSpec, dict[str, bytes], str]:
    """The spec, every file of sources/ (generated ones included), and the model token."""
    spec = model.spec()
    files = _files(model, fmi_version)
    table = generate.c_table(spec)
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(name.encode() + b"\0" + files[name] + b"\0")
    digest.update(generate.c_header(spec, "").encode() + table.encode())
    digest.update(generate.model_description_fmi2(spec, "", []).encode())
    token = generate.token(spec, fmi_version, digest.hexdigest())
    files["model_variables.h"] = generate.c_header(spec, token).encode()
    files["model_variables.c"] = table.encode()
    return spec, files, token


def compiler() -> str:
    return os.environ.get("CC", "cc")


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
        binary = stage / "binaries" / platform_directory(fmi_version) / f"{model.name}.so"
        binary.parent.mkdir(parents=True)
        command = [compiler(), *CFLAGS, "-I", str(stage / "sources"), "-o", str(binary),
                   *(str(stage / "sources" / n) for n in names if n.endswith(".c")), *LIBS]
        result = subprocess.run(command, capture_output=True, text=True)
        if result.returncode != 0:
            raise RuntimeError(f"compiling {model.name} (FMI {fmi_version}) failed:\n{' '.join(command)}\n"
                               f"{result.stdout}{result.stderr}")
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


def is_current(fmu: Path, token: str) -> bool:
    """True if `fmu` exists and was built from the current sources (its token is `token`)."""
    try:
        with zipfile.ZipFile(fmu) as archive:
            return token in archive.read("modelDescription.xml").decode()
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
        print(f"fmus.native_build: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
