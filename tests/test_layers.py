"""The package's layers import one way: commands -> campaign/review/report -> tracking/sim/
hardware/calibrate -> geometry -> rig/settings. Read from the source with ast (imports inside
functions and under TYPE_CHECKING count too), so that it stays so."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "ruanvision"

#: Layer of each top-level module or subpackage of ruanvision, highest first.
LAYERS: dict[str, int] = {
    # the command line
    "__main__": 5, "cli": 5, "commands": 5,
    # what a user runs: campaigns, their review, datasets, predictions, reports
    "campaign": 4, "review": 4, "report": 4, "dataset": 4, "predict": 4, "workspaces": 4,
    "model": 4, "hysteresis": 4, "reach": 4,
    "devices": 4, "rigcheck": 4, "preview": 4,
    # the parts: tracking, the simulated rig, the real hardware, calibration
    "tracking": 3, "sim": 3, "hardware": 3, "calibrate": 3,
    # pure geometry
    "geometry": 2,
    # the rig file, its settings and the vocabulary everything shares
    "rig": 1, "settings": 1, "tables": 1, "configs": 1, "errors": 1, "clock": 1, "_types": 1,
    "inputs": 1, "__init__": 1,
}
#: Within layer 3 the parts stay apart; the simulated rig alone builds on the real one's
#: protocols (the simulated board speaks the serial protocol, the simulated cameras deliver Frames).
ALLOWED_ACROSS = {("sim", "hardware")}


def _part(module: str) -> str:
    """``ruanvision.campaign.runner`` -> ``campaign``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module) of every ruanvision import in ``path``."""
    module = _module_name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            names = [target]
            if node.module is None:  # "from .. import dataset": a module, or a name of the package
                folder = PACKAGE.parent.joinpath(*target.split("."))
                names = [f"{target}.{a.name}" if (folder / a.name).is_dir()
                         or (folder / f"{a.name}.py").is_file() else target for a in node.names]
            out += [(node.lineno, n) for n in names if n.startswith("ruanvision")]
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.startswith("ruanvision")]
    return out


def _violations() -> list[str]:
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        me = _part(_module_name(path)) if path.parent != PACKAGE else path.stem
        for line, target in _imports(path):
            other = _part(target)
            if other == me or (other == "__init__" and target == "ruanvision"):
                continue
            where = f"{path.relative_to(PACKAGE.parent)}:{line} imports {target}"
            if me not in LAYERS or other not in LAYERS:
                found.append(f"{where}: {me if me not in LAYERS else other!r} has no layer in LAYERS")
            elif LAYERS[other] > LAYERS[me]:
                found.append(f"{where}: layer {LAYERS[me]} must not import layer {LAYERS[other]}")
            elif LAYERS[other] == LAYERS[me] == 3 and (me, other) not in ALLOWED_ACROSS:
                found.append(f"{where}: {me}/ and {other}/ are separate parts")
    return found


def test_every_import_goes_down_the_layers():
    assert _violations() == []


@pytest.mark.parametrize(("source", "wrong"), [
    ("from ..campaign import runner\n", "layer 3 must not import layer 4"),
    ("from ..sim import robot\n", "hardware/ and sim/ are separate parts"),
    ("def f():\n    from ..commands import track\n", "layer 3 must not import layer 5"),
])
def test_the_check_sees_a_wrong_import(tmp_path, monkeypatch, source, wrong):
    fake = tmp_path / "ruanvision"
    (fake / "hardware").mkdir(parents=True)
    (fake / "__init__.py").write_text("")
    (fake / "hardware" / "__init__.py").write_text("")
    (fake / "hardware" / "bad.py").write_text(source)
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", fake)
    problems = _violations()
    assert len(problems) == 1 and wrong in problems[0], problems
