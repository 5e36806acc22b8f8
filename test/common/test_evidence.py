"""The one comparison of two models' errors (common.evidence), and that its callers use it."""
from __future__ import annotations

import ast
import math
from pathlib import Path

import pytest
from recog_ros.common.evidence import beats, within

NAN, INF = math.nan, math.inf
ROOT = Path(__file__).resolve().parents[2] / "recog_ros"


@pytest.mark.parametrize("a, b, margin, expected", [
    (0.97, 1.0, 0.02, True), (0.98, 1.0, 0.02, False), (0.99, 1.0, 0.0, True),
    (1.0, 1.0, 0.0, False), (NAN, 1.0, 0.0, False), (INF, 1.0, 0.5, False),
    (0.5, NAN, 0.0, False)])
def test_beats_needs_a_finite_error_below_the_other_by_the_margin(a, b, margin, expected):
    assert beats(a, b, margin) is expected


@pytest.mark.parametrize("a, b, allowance, expected", [
    (1.02, 1.0, 0.02, True), (1.03, 1.0, 0.02, False), (1.0, 1.0, 0.0, True),
    (NAN, 1.0, 10.0, False), (INF, 1.0, 10.0, False)])
def test_within_allows_the_allowance_above_the_other_and_no_more(a, b, allowance, expected):
    assert within(a, b, allowance) is expected


def test_between_beats_and_within_lies_the_hysteresis():
    # a challenger 1 % better does not replace a keeper, and a keeper 1 % worse is not dropped
    assert not beats(0.99, 1.0, 0.02) and within(1.01, 1.0, 0.02)


def comparisons_of_two_errors(path: Path) -> list[int]:
    """Lines that compare a name against another times ``(1 +- something)``: a second rule."""
    lines = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Compare) and len(node.comparators) == 1:
            right = node.comparators[0]
            if isinstance(right, ast.BinOp) and isinstance(right.op, ast.Mult):
                factor = right.right
                if isinstance(factor, ast.BinOp) and isinstance(factor.left, ast.Constant) \
                        and factor.left.value == 1.0 and isinstance(factor.op, (ast.Add, ast.Sub)):
                    lines.append(node.lineno)
    return lines


def test_no_module_writes_its_own_better_by_a_margin():
    found = {str(p.relative_to(ROOT)): comparisons_of_two_errors(p)
             for p in ROOT.rglob("*.py") if p.name != "evidence.py"}
    assert not {k: v for k, v in found.items() if v}, "use common.evidence.beats / within"
