"""The import rule: controller and emulator meet only on the bus, through canwire and the DBC.

Static: every module of controller/, emulator/ and canwire/ parsed with `ast` (absolute and
relative imports, at any depth, plus importlib.import_module/__import__ with literal names).
Runtime: a fresh interpreter imports the controller and must not have loaded any emulator module.
Frames are built only through cantools: no struct packing or int byte conversion in the packages.
Rigs: on each side a rig is a folder `<side>/rigs/<rig>/`; the spine (everything else on that
side) imports no rig but through the registry `<side>/rigs/__init__.py`, and a rig imports the
spine and itself, never another rig. Both rules are checked for every folder found.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("controller", "emulator", "canwire")
FORBIDDEN = {
    "controller": ("emulator",),
    "emulator": ("controller",),
    "canwire": ("controller", "emulator"),
}
STRUCT_FUNCS = {"pack", "unpack", "pack_into", "unpack_from", "iter_unpack", "Struct"}
INT_BYTES = {"to_bytes", "from_bytes"}
BEYOND_TOP = "<relative import beyond top-level package>"


def module_name(path: Path, root: Path) -> tuple[str, bool]:
    """Dotted name of `path` under `root`, and whether it is a package's __init__."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    is_package = parts[-1] == "__init__"
    if is_package:
        parts = parts[:-1]
    return ".".join(parts), is_package


def imported_modules(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in `source`, relative ones resolved."""
    tree = ast.parse(source)
    package = module if is_package else module.rpartition(".")[0]
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".") if package else []
                if node.level > len(base_parts):  # Python refuses it; so do we
                    found.append((node.lineno, BEYOND_TOP))
                    continue
                base = ".".join(base_parts[: len(base_parts) - (node.level - 1)])
                target = ".".join(p for p in (base, node.module or "") if p)
            else:
                target = node.module or ""
            found.append((node.lineno, target))
            # `from . import x` / `from pkg import sub` may name submodules
            found += [(node.lineno, f"{target}.{alias.name}" if target else alias.name) for alias in node.names]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
            if name in ("import_module", "__import__") and isinstance(node.args[0].value, str):
                found.append((node.lineno, node.args[0].value))
    return found


def violates(target: str, forbidden: tuple[str, ...]) -> bool:
    return target == BEYOND_TOP or any(target == f or target.startswith(f + ".") for f in forbidden)


def import_violations(root: Path, package: str) -> list[str]:
    problems = []
    for path in sorted((root / package).rglob("*.py")):
        module, is_package = module_name(path, root)
        for line, target in imported_modules(path.read_text(encoding="utf-8"), module, is_package):
            if violates(target, FORBIDDEN[package]):
                problems.append(f"{path.relative_to(root)}:{line} imports {target}")
    return problems


SIDES = ("controller", "emulator")


def rig_names(root: Path, side: str) -> list[str]:
    """The rig folders of one side: packages directly under <side>/rigs/."""
    return sorted(p.parent.name for p in (root / side / "rigs").glob("*/__init__.py"))


def rig_of_module(module: str, side: str) -> str | None:
    """The rig a dotted module name belongs to (None for the spine and the registry)."""
    parts = module.split(".")
    return parts[2] if len(parts) > 2 and parts[:2] == [side, "rigs"] else None


def rig_violations(root: Path, side: str) -> list[str]:
    """Spine modules importing a rig, and rigs importing another rig."""
    registry = f"{side}.rigs"
    rigs = set(rig_names(root, side))
    problems = []
    for path in sorted((root / side).rglob("*.py")):
        module, is_package = module_name(path, root)
        own = rig_of_module(module, side)
        seen = set()  # `from x import y` yields x and x.y: one problem per line and rig
        for line, target in imported_modules(path.read_text(encoding="utf-8"), module, is_package):
            imported = rig_of_module(target, side)
            if imported not in rigs or imported == own or (line, imported) in seen:
                continue
            if own is None and module == registry:
                continue  # the registry is the one place that names the rigs
            seen.add((line, imported))
            who = "the spine" if own is None else f"rig {own}"
            problems.append(f"{path.relative_to(root)}:{line}: {who} imports {target}")
    return problems


def byte_packing_uses(source: str) -> list[tuple[int, str]]:
    """struct packing and int.to_bytes/from_bytes, however they are spelled."""
    tree = ast.parse(source)
    struct_aliases = set()
    uses = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in ("struct", "_struct"):
                    struct_aliases.add(alias.asname or alias.name)
                    uses.append((node.lineno, f"import {alias.name}"))
        elif isinstance(node, ast.ImportFrom) and node.module in ("struct", "_struct"):
            uses.append((node.lineno, f"from {node.module} import ..."))
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            if node.attr in INT_BYTES:
                uses.append((node.lineno, f".{node.attr}"))
            elif node.attr in STRUCT_FUNCS and isinstance(node.value, ast.Name) and node.value.id in struct_aliases | {"struct"}:
                uses.append((node.lineno, f"{node.value.id}.{node.attr}"))
    return uses


# ---- the checkers themselves catch what they must ------------------------------------------


@pytest.mark.parametrize(
    "source, module, is_package, expected",
    [
        ("import emulator", "controller.loop", False, "emulator"),
        ("import emulator.rigs as r", "controller.loop", False, "emulator.rigs"),
        ("from emulator.rigs import fine_stage", "controller.loop", False, "emulator.rigs.fine_stage"),
        ("def f():\n    from emulator import rig\n", "controller.loop", False, "emulator"),
        ("from ... import emulator", "controller.laws.pid", False, BEYOND_TOP),
        ("from ..emulator import rig", "controller.loop", False, BEYOND_TOP),
        ("from .. import loop", "controller.laws.pid", False, "controller.loop"),
        ("from .. import loop", "controller.laws", True, "controller.loop"),
        ("from ..rigs.fine_stage import x", "controller.laws.pid", False, "controller.rigs.fine_stage"),
        ("from . import cia402", "emulator.drives", True, "emulator.drives.cia402"),
        ("import importlib\nimportlib.import_module('emulator.rigs')", "controller.loop", False, "emulator.rigs"),
        ("class A:\n    def m(self):\n        import emulator\n", "controller.loop", False, "emulator"),
    ],
)
def test_import_checker_resolves(source: str, module: str, is_package: bool, expected: str) -> None:
    assert expected in [t for _, t in imported_modules(source, module, is_package)]


def test_import_checker_keeps_relative_imports_inside_the_package() -> None:
    targets = [t for _, t in imported_modules("from . import pid\nfrom .pid import x", "controller.laws.decoupling", False)]
    assert "controller.laws.pid" in targets
    assert not any(violates(t, ("emulator",)) for t in targets)
    assert not violates("emulator_tools", ("emulator",))
    assert violates(BEYOND_TOP, ("emulator",))
    assert violates("emulator.x", ("emulator",))


@pytest.mark.parametrize(
    "source",
    [
        "import struct\nstruct.pack('<h', 1)",
        "import struct as s\ns.unpack('<h', b'00')",
        "from struct import pack",
        "x = (5).to_bytes(2, 'little')",
        "x = int.from_bytes(b'00', 'little')",
        "def f(v):\n    return v.to_bytes(4, 'big')",
    ],
)
def test_byte_packing_checker_catches(source: str) -> None:
    assert byte_packing_uses(source)


def test_byte_packing_checker_allows_cantools_style_code() -> None:
    assert byte_packing_uses("data = bytes.fromhex('00')\nx = bytes(b | p for b, p in zip(a, b))\ny = arr.tobytes()") == []


# ---- the rule on the real tree -------------------------------------------------------------


@pytest.mark.parametrize("package", PACKAGES)
def test_package_has_modules(package: str) -> None:
    assert (ROOT / package / "__init__.py").is_file()
    assert len(list((ROOT / package).rglob("*.py"))) >= 2


@pytest.mark.parametrize("package", PACKAGES)
def test_no_forbidden_imports(package: str) -> None:
    assert import_violations(ROOT, package) == []


@pytest.mark.parametrize("side", SIDES)
def test_each_side_has_the_same_rig_folders(side: str) -> None:
    assert rig_names(ROOT, side) == rig_names(ROOT, "controller" if side == "emulator" else "emulator")
    assert {"fine_stage", "xy_table"} <= set(rig_names(ROOT, side))


@pytest.mark.parametrize("side", SIDES)
def test_spine_imports_no_rig_and_rigs_not_each_other(side: str) -> None:
    assert rig_violations(ROOT, side) == []


def test_rig_checker_sees_a_spine_or_cross_rig_import(tmp_path: Path) -> None:
    for folder in ("controller/rigs/a", "controller/rigs/b", "controller/laws"):
        (tmp_path / folder).mkdir(parents=True)
        (tmp_path / folder / "__init__.py").write_text("")
    (tmp_path / "controller" / "__init__.py").write_text("")
    (tmp_path / "controller" / "rigs" / "__init__.py").write_text("from controller.rigs import a, b\n")
    (tmp_path / "controller" / "laws" / "pid.py").write_text("from controller.rigs.a import law\n")
    (tmp_path / "controller" / "rigs" / "b" / "law.py").write_text("from ..a.model import M\nfrom . import own\n")
    problems = rig_violations(tmp_path, "controller")
    assert len(problems) == 2, problems
    assert "controller/laws/pid.py:1: the spine imports controller.rigs.a" in problems[0]
    assert "rig b imports controller.rigs.a.model" in problems[1]


@pytest.mark.parametrize("package", PACKAGES)
def test_frames_only_through_cantools(package: str) -> None:
    problems = [
        f"{path.relative_to(ROOT)}:{line} {what}"
        for path in sorted((ROOT / package).rglob("*.py"))
        for line, what in byte_packing_uses(path.read_text(encoding="utf-8"))
    ]
    assert problems == []


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )


def test_runtime_controller_core_loads_no_emulator_module() -> None:
    code = (
        "import controller.loop, controller.bus_io, controller.config; import sys; "
        "print([m for m in sys.modules if m == 'emulator' or m.startswith('emulator.')])"
    )
    result = _run(code)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


RUNTIME_ALL = """
import importlib, json, pkgutil, sys
import controller.loop, controller.bus_io, controller.config
import controller
names, failed = [], {}
for info in pkgutil.walk_packages(controller.__path__, "controller.",
                                  onerror=lambda n: failed.setdefault(n, "walk failed")):
    if info.name.rpartition(".")[2] == "__main__":
        continue  # importing it would run the program; it is still covered by the ast check
    names.append(info.name)
    try:
        importlib.import_module(info.name)
    except (Exception, SystemExit) as exc:  # a module under construction: report it, keep going
        failed[info.name] = f"{type(exc).__name__}: {exc}"
loaded = sorted(m for m in sys.modules if m.startswith("controller."))
emulator = sorted(m for m in sys.modules if m == "emulator" or m.startswith("emulator."))
print(json.dumps({"names": names, "failed": failed, "loaded": loaded, "emulator": emulator}))
"""


def test_runtime_every_controller_module_loads_no_emulator_module() -> None:
    result = _run(RUNTIME_ALL)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert {"controller.loop", "controller.bus_io", "controller.config"} <= set(report["names"])
    assert {"controller.loop", "controller.bus_io", "controller.config"} <= set(report["loaded"])
    # A module that could not be imported must not have failed for want of the emulator.
    assert not any("emulator" in why for why in report["failed"].values()), report["failed"]
    assert report["emulator"] == [], f"emulator modules loaded by the controller: {report['emulator']}"


def test_runtime_check_would_see_an_emulator_import() -> None:
    # The same probe, with an emulator import added, reports it: the check can fail.
    result = _run(
        "import controller.config, emulator.config; import sys; "
        "print([m for m in sys.modules if m == 'emulator' or m.startswith('emulator.')])"
    )
    assert result.returncode == 0, result.stderr
    assert "emulator.config" in result.stdout
