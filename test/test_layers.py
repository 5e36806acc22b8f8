"""
The subpackages are layers: each imports only the layers below it, and only ``ros`` imports rclpy.

This file is where the rule is written (``ALLOWED``; the README points here). It is read from
every module's import statements, relative ones resolved, so a lazy import inside a function
counts as much as one at the top. Beside it: the node process loads no training code, no module
of ``ros/`` reaches through the predictor's members, and no function outside the SUMO scene
generator is longer than ``MAX_FUNCTION_LINES``.
"""
from __future__ import annotations

import ast
from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]
ALLOWED = {
    "common": set(),
    "data": {"common"},
    "model": {"common"},
    "accel": {"common", "model"},
    # live learning as the node and its worker share it (the adaptation folder, the protocol,
    # the node's side): below both, so the node never loads the training stack (the worker is
    # started by module path) and the worker never loads the node's
    "live": {"common", "model"},
    "learning": {"common", "data", "model", "accel", "live"},
    "predictor": {"common", "data", "model", "accel", "live"},
    "msg_adapters": {"common", "data", "predictor"},
    "ros": {"common", "data", "model", "accel", "live", "predictor", "msg_adapters"},
    "tools": {"common", "data", "model", "accel", "live", "learning", "predictor", "msg_adapters",
              "ros"},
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


def test_the_node_process_loads_no_training_code():
    code = ("import sys, recog_ros.ros.node\n"
            "print(sorted(m for m in sys.modules if m.startswith('recog_ros.learning')))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, cwd=ROOT)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip() == "[]", run.stdout


def member_chains(text: str, name: str = "core") -> list[tuple[int, str]]:
    """(line, chain) of every ``core.a.b`` (or ``x.core.a.b``): two members deep into it."""
    found = []
    for node in ast.walk(ast.parse(text)):
        if not isinstance(node, ast.Attribute):
            continue
        chain, value = [node.attr], node.value
        while isinstance(value, ast.Attribute):
            chain.append(value.attr)
            value = value.value
        if isinstance(value, ast.Name):
            chain.append(value.id)
        chain.reverse()
        if name in chain and len(chain) - chain.index(name) - 1 >= 2:
            found.append((node.lineno, ".".join(chain)))
    # an outer attribute contains the inner ones: report each chain once, the longest
    return sorted({(line, chain) for line, chain in found
                   if not any(other != chain and other.startswith(chain + ".")
                              for _, other in found)})


def test_no_module_of_ros_or_live_reaches_through_the_predictor_s_members():
    """The node reads the predictor's status snapshot and calls its methods, nothing deeper."""
    bad = [f"{path.relative_to(ROOT)}:{line}: {chain}"
           for layer in ("ros", "live")
           for path in sorted((ROOT / "recog_ros" / layer).glob("*.py"))
           for line, chain in member_chains(path.read_text())]
    assert not bad, "\n".join(bad)


def test_the_chain_rule_catches_a_chain():
    assert member_chains("x = self.core.guard.state\n") == [(1, "self.core.guard.state")]
    assert member_chains("self.core.tick()\ncore.status()\n") == []


MAX_FUNCTION_LINES = 80


def test_no_function_is_over_eighty_lines_outside_the_scene_generator():
    long = []
    for path in sources():
        if "synth" in path.relative_to(ROOT).parts:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}: {length}")
    assert not long, "\n".join(long)


MAX_MODULE_LINES = 300


def test_no_module_is_over_three_hundred_lines_outside_the_scene_generator():
    """A module past this does more than one job: split it by job (docs/design-notes.md)."""
    long = [f"{path.relative_to(ROOT)}: {len(path.read_text().splitlines())}"
            for path in sources() if "synth" not in path.relative_to(ROOT).parts
            and len(path.read_text().splitlines()) > MAX_MODULE_LINES]
    assert not long, "\n".join(long)


def test_the_readme_layout_table_names_every_module():
    """A module the README's layout table does not name is one a new reader cannot find."""
    readme = (ROOT / "README.md").read_text()
    layout = readme[readme.index("## Layout"):readme.index("\n## ", readme.index("## Layout") + 1)]
    missing = [str(path.relative_to(ROOT)) for path in sources()
               if path.name != "__init__.py" and "synth" not in path.relative_to(ROOT).parts
               and f"`{path.name}`" not in layout]
    assert not missing, f"not in the README's layout table: {missing}"


def test_no_module_binds_a_top_level_name_twice():
    """A constant bound twice means two things under one name (the second silently wins)."""
    twice = []
    for path in sources():
        seen: dict[str, int] = {}
        for node in ast.parse(path.read_text()).body:
            targets = node.targets if isinstance(node, ast.Assign) else (
                [node.target] if isinstance(node, ast.AnnAssign) else [])
            for target in targets:
                if isinstance(target, ast.Name):
                    if target.id in seen:
                        twice.append(f"{path.relative_to(ROOT)}:{node.lineno} {target.id} "
                                     f"(first at {seen[target.id]})")
                    seen.setdefault(target.id, node.lineno)
    assert not twice, "\n".join(twice)
