"""Counts of dropped inputs, by rule and by object, for the node's diagnostics."""
from __future__ import annotations

from collections import Counter

MAX_OBJECTS = 1000  # objects counted one by one; beyond it the rarest are forgotten


class Rejections:
    """Every dropped observation counted once: in total, per reason, per object."""

    def __init__(self):
        self.total = 0
        self.by_reason: Counter[str] = Counter()
        self.by_object: Counter[str] = Counter()

    def add(self, label: str, reason: str) -> None:
        self.total += 1
        self.by_reason[reason] += 1
        self.by_object[label] += 1
        if len(self.by_object) > MAX_OBJECTS:  # garbage ids must not grow this without end
            self.by_object = Counter(dict(self.by_object.most_common(MAX_OBJECTS // 2)))

    def summary(self, objects: int = 5) -> str:
        """'reason: n, ...; worst: label n, ...' for diagnostics ('' when nothing was dropped)."""
        if not self.total:
            return ""
        reasons = ", ".join(f"{reason}: {n}" for reason, n in sorted(self.by_reason.items()))
        worst = ", ".join(f"{label} {n}" for label, n in self.by_object.most_common(objects))
        return f"{reasons}; most: {worst}"
