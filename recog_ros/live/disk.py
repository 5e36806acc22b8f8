"""
The adaptation folder's disk bound (``adaptation_disk_mb``), across every site and the priors.

What goes first when the folder is over its bound, and what never goes: the current site's
accepted models and samples (bounded by its store's cap and ``sites.KEEP`` instead).
"""
from __future__ import annotations

import os
from pathlib import Path
import shutil

from .priors import Priors
from .sites import adaptation_root, file_size, SiteFolder, sites


def folder_bytes(root: Path) -> int:
    """Count the bytes of every file under ``root``."""
    return sum(file_size(Path(folder) / name) for folder, _, names in os.walk(root)
               for name in names)


def _last_used(site: SiteFolder) -> float:
    """Return when a site last stored a sample or a model (its folders' modification times)."""
    return max((_mtime(p) for p in (site.path, site.store_dir, site.models_dir)), default=0.0)


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:
        return 0.0


def enforce_disk_bound(root: str | Path, cap_bytes: int, current: str | None) -> list[str]:
    """
    Remove what matters least until ``root`` holds at most ``cap_bytes``; what was removed.

    In order: rolled-back models (oldest first); other sites' samples, least recently used
    site first, oldest part first; other sites' models but the one each resumes; priors but
    the newest; other sites whole. The current site's own samples and models are bounded by
    its store's cap and :data:`KEEP`, never here: what it accepted stays.
    """
    root = adaptation_root(str(root))
    used = folder_bytes(root)
    removed: list[str] = []

    def remove(path: Path) -> None:
        nonlocal used
        size = file_size(path)
        path.unlink(missing_ok=True)
        used -= size
        removed.append(str(path.relative_to(root)))

    if used <= cap_bytes:
        return removed
    others = sorted((s for s in sites(root) if s.site != current), key=_last_used)
    rolled = sorted((p for s in sites(root) for p in s.models_dir.glob("*.rolled_back.*")),
                    key=_mtime)
    steps = [iter(rolled),
             (part for s in others for part in s.store_parts()),
             (p for s in others for m in s.models()
              if s.resume() is None or m.number != s.resume().number
              for p in (m.path, m.path.with_suffix(".json"))),
             (p for prior in Priors(root).kept()[:-1]
              for p in (prior.path, prior.path.with_suffix(".json")))]
    for step in steps:
        for path in step:
            if used <= cap_bytes:
                return removed
            remove(path)
    for other in others:
        if used <= cap_bytes:
            break
        used -= folder_bytes(other.path)
        shutil.rmtree(other.path, ignore_errors=True)
        removed.append(other.site)
    return removed
