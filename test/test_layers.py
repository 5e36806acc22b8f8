"""
The subpackages are layers: each imports only the layers below it, and only ``ros`` imports rclpy.

The rules (README "Layout", docs/design-notes.md) are read from every module's import statements,
relative ones resolved, so a lazy import inside a function counts as much as one at the top.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ALLOWED = {
    "common": set(),
    "data": {"common"},
    "model": {"common"},
    "accel": {"common", "model"},
    "learning": {"common", "data", "model", "accel"},
    "predictor": {"common", "data", "model", "accel"},
    "msg_adapters": {"common", "data", "predictor"},
    "ros": {"common", "data", "model", "accel", "learning", "predictor", "msg_adapters"},
    "tools": {"common", "data", "model", "accel", "learning", "predictor", "msg_adapters", "ros"},
}
ROS_ONLY = ("rclpy",)


def layer_of(module: str) -> str | None:
    """Layer of a dotted module name of this project, None for anything else."""
    parts = module.split(".")
    if parts[0] == "msg_adapters":
        return "msg_adapters"
    if parts[0] == "recog_ros" and len(parts) > 1 and parts[1] in ALLOWED:
        return parts[1]
    return None


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path, text: str) -> list[tuple[int, str]]:
    """(line, absolute module) of every import statement in a file's text."""
    package = module_name(path)
    if path.name != "__init__.py":
        package = package.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(text, str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
                # "from . import x" names submodules: judge each one
                found += ([(node.lineno,
                            f"{name}.{a.name}") for a in node.names] if not node.module
                          else [(node.lineno, name)])
            else:
                found.append((node.lineno, node.module))
    return found


def sources() -> list[Path]:
    return sorted([*ROOT.glob("recog_ros/**/*.py"), *ROOT.glob("msg_adapters/**/*.py")])


def violations(files: dict[Path, str]) -> list[str]:
    bad = []
    for path, text in files.items():
        own = layer_of(module_name(path))
        for line, target in imports(path, text):
            where = f"{path.relative_to(ROOT)}:{line}"
            if target.split(".")[0] in ROS_ONLY and own != "ros":
                bad.append(f"{where} imports {target} outside the ROS layer")
            other = layer_of(target)
            upward = own is not None and other not in (None, own) and other not in ALLOWED[own]
            if upward:
                bad.append(f"{where}: layer {own} imports {target} (layer {other})")
    return bad


def test_every_module_belongs_to_a_layer():
    stray = [str(p.relative_to(ROOT)) for p in sources()
             if layer_of(module_name(p)) is None and module_name(p) != "recog_ros"]
    assert not stray, f"modules outside the layer folders: {stray}"


def test_no_layer_imports_a_higher_one_and_only_ros_imports_rclpy():
    bad = violations({path: path.read_text() for path in sources()})
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("text, expected", [
    ("from ..tools.cli import main\n", "layer data imports recog_ros.tools.cli"),
    ("import rclpy\n", "imports rclpy outside the ROS layer"),
    ("def f():\n    from recog_ros.learning import samples\n",
     "layer data imports recog_ros.learning"),
])
def test_the_check_catches_an_upward_or_rclpy_import(text, expected):
    """The rule itself fails on a planted violation (so the test above can fail)."""
    (found,) = violations({ROOT / "recog_ros" / "data" / "planted.py": text})
    assert expected in found
