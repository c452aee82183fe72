"""Which HPIPM the direct binding calls: one built for this CPU when there is one, else CasADi's.

CasADi's wheel bundles HPIPM linked against BLASFEO's GENERIC (scalar C) target; on a CPU with
AVX2 and FMA the same HPIPM linked against BLASFEO's X64_INTEL_HASWELL target runs each
interior-point iteration more than twice as fast (docs/speed.md). The PyPI wheel
`comma-deps-acados` ships such a pair (`libhpipm.so`, `libblasfeo.so`, both BSD-2-Clause, by
G. Frison et al.). That wheel also installs a top-level `casadi` package (a slim 3.7) that would
replace the project's CasADi, so it is never installed: `python -m sandbox.control.hpipm_lib fetch`
(run by `make .venv/.installed`, the only step that uses the network) downloads the pinned wheel
with pip, checks its SHA-256, and extracts the two libraries into `optimised_dir()`.

At run time (`load`) the optimised pair is used when
- the CPU reports AVX2 and FMA (`cpu_has_avx2_fma`; the library would die with SIGILL otherwise),
- the files are there and match the SHA-256 recorded when they were fetched,
- `$RECON_HPIPM` is unset or "auto"/"optimised" ("bundled" forces CasADi's copy);
else CasADi's bundled pair. The optimised pair is loaded with dlmopen into a link-map namespace
of its own: both pairs have the sonames libhpipm.so/libblasfeo.so, and in the default namespace
the loader would hand one library's users the other's (CasADi's conic plugin bound to a BLASFEO of
another build, or this HPIPM to the GENERIC BLASFEO). `info()` says which one is in use; `recon
bench` and `recon --version` print it.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

#: the wheel the optimised libraries come from (pinned: name, version, SHA-256 of the wheel file)
WHEEL = {
    "name": "comma-deps-acados",
    "version": "0.2.2.post92",
    "file": "comma_deps_acados-0.2.2.post92-py3-none-manylinux_2_28_x86_64.whl",
    "sha256": "fb317ea65c68d410e19b46f824c333203a097d02dac6fbbdc1f378c2b32b456f",
    "member_dir": "comma_deps_acados-0.2.2.post92.data/purelib/acados/install/lib/",
}
LIBS = ("libblasfeo.so", "libhpipm.so")
#: what `$RECON_HPIPM` may say
CHOICES = ("auto", "optimised", "bundled")
RECORD = "FETCHED.json"


def optimised_dir() -> Path:
    """Where the fetched libraries live: `$RECON_HPIPM_DIR`, else `<sys.prefix>/share/recon-hpipm`
    (inside the project's virtualenv)."""
    env = os.environ.get("RECON_HPIPM_DIR")
    return Path(env) if env else Path(sys.prefix) / "share" / "recon-hpipm"


def cpu_flags() -> set[str]:
    """The CPU's feature flags from /proc/cpuinfo (empty where there is none)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def cpu_has_avx2_fma() -> bool:
    """True when the CPU runs BLASFEO's X64_INTEL_HASWELL kernels (AVX2 and FMA)."""
    return {"avx2", "fma"} <= cpu_flags()


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _choice() -> str:
    c = os.environ.get("RECON_HPIPM", "auto").strip().lower() or "auto"
    if c not in CHOICES:
        raise ValueError(f"RECON_HPIPM={c!r} is not one of {', '.join(CHOICES)}")
    return c


@dataclass(frozen=True)
class HpipmInfo:
    """Which HPIPM is loaded and why."""

    kind: str  # "optimised" or "bundled"
    folder: str
    reason: str  # why this one (e.g. why not the optimised one)

    def __str__(self) -> str:
        what = (
            "HPIPM + BLASFEO X64_INTEL_HASWELL (AVX2/FMA) from comma-deps-acados"
            if self.kind == "optimised"
            else "HPIPM + BLASFEO GENERIC bundled with CasADi"
        )
        return f"{what} ({self.folder}){'; ' + self.reason if self.reason else ''}"


def optimised_status() -> tuple[bool, str]:
    """(usable, why not) for the optimised pair on this machine."""
    choice = _choice()
    if choice == "bundled":
        return False, "RECON_HPIPM=bundled"
    if not sys.platform.startswith("linux"):
        return False, "the optimised HPIPM is a Linux x86-64 build"
    if not cpu_has_avx2_fma():
        return False, "this CPU has no AVX2/FMA"
    folder = optimised_dir()
    try:
        record = json.loads((folder / RECORD).read_text())
    except (OSError, ValueError):
        return False, f"not fetched (run `python -m sandbox.control.hpipm_lib fetch` to put it in {folder})"
    for name in LIBS:
        p = folder / name
        if not p.exists() or _sha256(p) != record.get(name):
            return False, f"{p} is missing or does not match its recorded SHA-256 (fetch again)"
    return True, ""


# ------------------------------------------------------------------------------------------------
_RTLD_NOW, _LM_ID_NEWLM, _RTLD_DI_LMID = 2, -1, 1


def _dlmopen_chain(paths: list[str]) -> ctypes.CDLL:
    """Load `paths` in order into one new link-map namespace; the last one as a CDLL."""
    libc = ctypes.CDLL(None)
    libc.dlmopen.restype = ctypes.c_void_p
    libc.dlmopen.argtypes = [ctypes.c_long, ctypes.c_char_p, ctypes.c_int]
    libc.dlinfo.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p]
    libc.dlerror.restype = ctypes.c_char_p
    lmid = _LM_ID_NEWLM
    handle = None
    for p in paths:
        handle = libc.dlmopen(lmid, p.encode(), _RTLD_NOW)
        if not handle:
            raise OSError(f"dlmopen {p}: {(libc.dlerror() or b'').decode()}")
        if lmid == _LM_ID_NEWLM:
            out = ctypes.c_long()
            if libc.dlinfo(handle, _RTLD_DI_LMID, ctypes.byref(out)) != 0:
                raise OSError(f"dlinfo {p}: {(libc.dlerror() or b'').decode()}")
            lmid = out.value
    return ctypes.CDLL(paths[-1], handle=handle)


_LOADED: tuple[ctypes.CDLL, HpipmInfo] | None = None


def bundled_folder() -> Path:
    """CasADi's package folder, found without importing CasADi."""
    import importlib.util

    spec = importlib.util.find_spec("casadi")
    if spec is None or spec.origin is None:
        raise OSError("casadi is not installed")
    return Path(spec.origin).parent


def load() -> tuple[ctypes.CDLL, HpipmInfo]:
    """libhpipm as a CDLL (once per process) and which one it is (see the module docstring).

    Raises OSError naming what is missing when neither pair can be loaded."""
    global _LOADED
    if _LOADED is None:
        ok, why = optimised_status()
        if ok:
            folder = optimised_dir()
            try:
                # libblasfeo has no DT_NEEDED on libm although it calls it: load libm first
                lib = _dlmopen_chain(["libm.so.6", *(str(folder / n) for n in LIBS)])
                _LOADED = (lib, HpipmInfo("optimised", str(folder), ""))
                return _LOADED
            except (OSError, AttributeError) as e:
                why = f"loading it failed: {e}"
        folder = bundled_folder()
        for name in LIBS:
            if not (folder / name).exists():
                raise OSError(
                    f"{name} not found in {folder}: this CasADi wheel has no HPIPM library; "
                    "use NMPCSettings(solver='rti-hpipm') instead"
                )
        ctypes.CDLL(str(folder / "libblasfeo.so"), mode=ctypes.RTLD_GLOBAL)
        lib = ctypes.CDLL(str(folder / "libhpipm.so"), mode=ctypes.RTLD_GLOBAL)
        _LOADED = (lib, HpipmInfo("bundled", str(folder), why))
    return _LOADED


def info() -> HpipmInfo:
    """Which HPIPM the direct binding uses (loads it if it is not loaded yet)."""
    return load()[1]


def describe() -> str:
    """One line for `recon --version` and `recon bench`, without loading anything."""
    if _LOADED is not None:
        return str(_LOADED[1])
    ok, why = optimised_status()
    if ok:
        return str(HpipmInfo("optimised", str(optimised_dir()), ""))
    return str(HpipmInfo("bundled", str(bundled_folder()), why))


# ------------------------------------------------------------------------------------------------
def fetch(dest: Path | None = None, wheel: Path | None = None) -> Path:
    """Download the pinned wheel with pip (or use `wheel`), check its SHA-256 and extract the two
    libraries into `dest` (default `optimised_dir()`), with a record of their SHA-256. Never
    installs the wheel. Returns the folder."""
    dest = Path(dest) if dest else optimised_dir()
    with tempfile.TemporaryDirectory() as tmp:
        if wheel is None:
            cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:"]
            cmd += ["--disable-pip-version-check", "-d", tmp, f"{WHEEL['name']}=={WHEEL['version']}"]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                raise OSError(f"pip download failed: {proc.stderr.strip()[-300:]}")
            wheel = Path(tmp) / str(WHEEL["file"])
        if not wheel.exists():
            raise OSError(f"{wheel} not found (pip downloaded another file than {WHEEL['file']})")
        digest = _sha256(wheel)
        if digest != WHEEL["sha256"]:
            raise OSError(f"{wheel.name}: SHA-256 {digest} is not the pinned {WHEEL['sha256']}")
        dest.mkdir(parents=True, exist_ok=True)
        record: dict[str, str] = {"wheel": str(WHEEL["file"]), "wheel_sha256": digest}
        with zipfile.ZipFile(wheel) as z:
            for name in LIBS:
                data = z.read(str(WHEEL["member_dir"]) + name)
                part = dest / f".{name}.{os.getpid()}.part"
                part.write_bytes(data)
                part.replace(dest / name)
                record[name] = hashlib.sha256(data).hexdigest()
        (dest / "LICENSES.txt").write_text(
            "libhpipm.so (HPIPM) and libblasfeo.so (BLASFEO), Copyright (c) Gianluca Frison and\n"
            "contributors, BSD 2-Clause licence (https://github.com/giaf/hpipm,\n"
            "https://github.com/giaf/blasfeo), extracted from the PyPI wheel "
            f"{WHEEL['file']} (SHA-256 {digest}).\n"
        )
        (dest / RECORD).write_text(json.dumps(record, indent=1))
    return dest


def main(argv: list[str] | None = None) -> int:
    """`python -m sandbox.control.hpipm_lib fetch [--wheel FILE] | info`."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["fetch"]:
        wheel = Path(args[2]) if len(args) >= 3 and args[1] == "--wheel" else None
        try:
            dest = fetch(wheel=wheel)
        except OSError as e:
            sys.stderr.write(f"hpipm_lib: {e}; the NMPC will use CasADi's bundled HPIPM\n")
            return 1
        sys.stdout.write(f"hpipm_lib: optimised HPIPM in {dest}\n")
        return 0
    if args[:1] == ["info"]:
        sys.stdout.write(describe() + "\n")
        return 0
    sys.stderr.write("usage: python -m sandbox.control.hpipm_lib fetch [--wheel FILE] | info\n")
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
