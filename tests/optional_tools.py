"""Optional tools: what a test needs beyond Python, the project's dependencies and a C compiler.

A test that needs one carries the marker `@pytest.mark.needs("valgrind")` (or, for a module
that imports the tool, calls `require("libcosim")` before the import). Where the tool is
missing the test is skipped with the reason and the command that installs it; with
REQUIRE_ENV set (`.ci/run` sets it, having installed them all) the same test fails instead,
so CI runs every test and a missing install step shows.
"""
from __future__ import annotations

import ctypes.util
import importlib.util
import os
import shutil
import subprocess
from dataclasses import dataclass
from functools import cache
from typing import Callable

import pytest

REQUIRE_ENV = "USV_COSIM_REQUIRE_OPTIONAL_TOOLS"


def _commands(*names: str) -> Callable[[], list[str]]:
    return lambda: [name for name in names if shutil.which(name) is None]


def _modules(*names: str) -> Callable[[], list[str]]:
    return lambda: [name for name in names if importlib.util.find_spec(name) is None]


def _libraries(*names: str) -> Callable[[], list[str]]:
    """The shared libraries (`tbb` for libtbb.so) the dynamic loader cannot find."""
    return lambda: [f"lib{name}" for name in names if ctypes.util.find_library(name) is None]


def _all(*checks: Callable[[], list[str]]) -> Callable[[], list[str]]:
    return lambda: [missing for check in checks for missing in check()]


def _sanitizers() -> list[str]:
    """['cc -fsanitize=address,undefined'] unless cc builds and runs a sanitized program."""
    if shutil.which("cc") is None:
        return ["cc"]
    probe = subprocess.run(["cc", "-x", "c", "-fsanitize=address,undefined", "-o", os.devnull, "-"],
                           input="int main(void) { return 0; }\n", capture_output=True, text=True)
    return [] if probe.returncode == 0 else ["cc -fsanitize=address,undefined"]


#: where the DCPLib sources are (the DCP implementation the interoperability tests run against)
DCPLIB_ENV = "USV_COSIM_DCPLIB"


def dcplib_source() -> str:
    """The DCPLib source tree: $USV_COSIM_DCPLIB, by default ../shared/vendor/DCPLib next to the repository."""
    default = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "..", "shared", "vendor", "DCPLib")
    return os.path.abspath(os.environ.get(DCPLIB_ENV) or default)


def _dcplib() -> list[str]:
    """What DCPLib's build needs and is missing: cmake, a C++ compiler with the asio, Xerces-C and
    libzip headers, the sources."""
    missing = _commands("cmake", "c++")()
    if not missing:
        for header, package in (("asio.hpp", "libasio-dev"), ("xercesc/util/PlatformUtils.hpp", "libxerces-c-dev"),
                                ("zip.h", "libzip-dev")):
            probe = subprocess.run(["c++", "-x", "c++", "-fsyntax-only", "-"], input=f"#include <{header}>\n",
                                   capture_output=True, text=True)
            if probe.returncode != 0:
                missing.append(package)
    if not os.path.isfile(os.path.join(dcplib_source(), "CMakeLists.txt")):
        missing.append(f"the DCPLib sources in {dcplib_source()} (${DCPLIB_ENV})")
    return missing


def _netns() -> list[str]:
    """What a real impaired link (tests/impaired_link.py) lacks here: iproute2, root (a network
    namespace made and removed), and netem in the kernel or iptables for its NFQUEUE stand-in."""
    if shutil.which("ip") is None or shutil.which("tc") is None:
        return ["iproute2"]
    from impaired_link import netem_available  # noqa: PLC0415 (the tests' folder is on the path)
    try:
        netem = netem_available()
    except subprocess.CalledProcessError:
        return ["root (ip netns add)"]
    return [] if netem or shutil.which("iptables") else ["iptables (the kernel has no netem)"]


@dataclass(frozen=True)
class Tool:
    """An optional tool: `missing()` lists what of it is not there; `install` gets it."""

    missing: Callable[[], list[str]]
    install: str


TOOLS = {
    "binutils": Tool(_commands("readelf", "nm"), "apt-get install binutils"),
    "valgrind": Tool(_commands("valgrind"), "apt-get install valgrind"),
    "aarch64": Tool(_commands("aarch64-linux-gnu-gcc", "qemu-aarch64"),
                    "apt-get install crossbuild-essential-arm64 qemu-user, then `make fmus` adds the aarch64 binaries"),
    "sanitizers": Tool(_sanitizers, "apt-get install gcc (its libasan and libubsan)"),
    "libcosim": Tool(_modules("libcosimpy"), "pip install -r requirements-dev.lock (libcosimpy)"),
    "dcplib": Tool(_dcplib, "apt-get install cmake g++ libasio-dev libxerces-c-dev libzip-dev, and DCPLib's sources "
                            f"(modelica/DCPLib) in ../shared/vendor/DCPLib or ${DCPLIB_ENV}"),
    "netns": Tool(_netns, "apt-get install iproute2 iptables, and run as root (network namespaces, veth pairs, "
                          "tc netem or iptables NFQUEUE)"),
    "ecos": Tool(_all(_modules("ecospy"), _libraries("tbb")), "apt-get install libtbb12 (ecospy, of requirements-dev.lock, loads it)"),
    "fmu-manipulation-toolbox": Tool(_modules("fmu_manipulation_toolbox"),
                                     "pip install -r requirements-dev.lock (fmu-manipulation-toolbox)"),
}


@cache
def missing_reason(name: str) -> str | None:
    """Why the optional tool `name` cannot be used here (with its install command), or None."""
    if name not in TOOLS:
        raise KeyError(f"unknown optional tool {name!r}: add it to TOOLS in tests/optional_tools.py")
    tool = TOOLS[name]
    missing = tool.missing()
    return f"{', '.join(missing)} not installed: {tool.install}" if missing else None


def required() -> bool:
    """Whether a missing optional tool fails its tests (CI) rather than skipping them."""
    return os.environ.get(REQUIRE_ENV, "") not in ("", "0")


def require(name: str, *, module_level: bool = True) -> None:
    """Skip (or, under REQUIRE_ENV, fail) the calling test or module unless tool `name` is here."""
    reason = missing_reason(name)
    if reason is None:
        return
    if required():
        pytest.fail(f"optional tool {name!r} required ({REQUIRE_ENV} is set): {reason}", pytrace=False)
    pytest.skip(f"needs {name}: {reason}", allow_module_level=module_level)
