"""
The reference set: a few hundred held-out SUMO samples that ship with the package.

Live adaptation learns from a stream that may be wrong (a faulty tracker, a shifted calibration,
someone feeding it on purpose), and a candidate that learnt the fault also beats the live model
on the newest samples of that stream. So a candidate must also stay near the packaged model on
samples from elsewhere: this set, cut from the held-out seeds 101-102 of the three families
(never trained on), spread in time over each recording. ``make reference-set`` writes it:

    python -m recog_ros.learning.reference --data data/eval_th30_tf50 --out PACKAGED/reference
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from .samples import SampleSet
from ..model.checkpoint import PACKAGED_DIR

REFERENCE = PACKAGED_DIR / "reference_th30_tf50"
PER_SCENARIO = 60


def reference_subset(samples: SampleSet, per_scenario: int = PER_SCENARIO) -> SampleSet:
    """Pick ``per_scenario`` samples of each scenario, evenly spread over its anchor frames."""
    chosen = []
    for s in range(len(samples.scenarios)):
        own = np.flatnonzero(samples.scenario_index == s)
        own = own[np.argsort(samples.frame_id[own], kind="stable")]
        if own.size:
            chosen.append(own[np.linspace(0, own.size - 1, min(per_scenario, own.size))
                              .round().astype(np.int64)])
    return samples.subset(np.unique(np.concatenate(chosen)))


def load_reference(th: int, tf: int, path: Path = REFERENCE) -> SampleSet | None:
    """Load the shipped reference set, if it is there and a model of ``th`` / ``tf`` reads it."""
    if not (path / "samples.npz").is_file():
        return None
    reference = SampleSet.load(path)
    return reference if reference.th >= th and reference.tf == tf else None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="write the reference set of live adaptation")
    parser.add_argument("--data", type=Path, required=True, help="a held-out sample cache")
    parser.add_argument("--out", type=Path, default=REFERENCE)
    parser.add_argument("--per-scenario", type=int, default=PER_SCENARIO)
    args = parser.parse_args(argv)
    subset = reference_subset(SampleSet.load(args.data), args.per_scenario)
    subset.meta.update(reference_of=str(args.data), per_scenario=args.per_scenario)
    subset.save(args.out, compressed=True)
    print(f"{args.out}: {len(subset)} samples of {len(subset.scenarios)} scenarios")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
