"""
A bundled bag's updates through the predictor in order, without ROS timing: the golden run.

Every Odometry of ``bags/sumo_roundabout_s100`` goes through the core as the node's tick loop
hands it over (judged, filed, grouped into updates); after each frame the core is ticked until it
has nothing more, each result scored as the node scores it. Time is the bag's own: each message
arrives at its stamp, and the clock reads that stamp, so the grouping into updates and the pruning
do not depend on how fast this host runs.

Three runs: the packaged GH (one path), the packaged six-mode GH (all modes), and the GH model
with no map yet (its packaged no-map GR predicts). ``python test/predictor/golden_replay.py
--out test/predictor/golden/roundabout_s100.npz`` (in ``PINNED_ENV``) writes the golden file;
``test_golden.py`` runs it in a process of its own, with the arithmetic pinned to one
instruction set (``PINNED_ENV``) and compares. It was written before the structure change of
issue 31 and must stay unchanged by any change that leaves behaviour as it is; the six-mode
run was written again each time issue 33 replaced the packaged six-mode GH (the other two runs
compared equal, to 2e-13 m at most, and were kept as they were).
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import sys

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
BAG = ROOT / "bags" / "sumo_roundabout_s100"
GOLDEN = Path(__file__).parent / "golden" / "roundabout_s100.npz"
SECONDS = 15.0
POINTS = slice(10, None, 20)  # points 10, 30, 50 of every path are kept (1 s, 3 s, 5 s)
MODE_UPDATE_STRIDE = 5   # every fifth update's modes are kept
#: one instruction set for MKL, oneDNN, ATen and Numba, so that another host computes the same
#: float32 numbers (an AVX-512 host would otherwise round differently from an AVX2 one)
PINNED_ENV = {"MKL_CBWR": "AVX2,STRICT", "ONEDNN_MAX_CPU_ISA": "AVX2",
              "ATEN_CPU_CAPABILITY": "avx2", "NUMBA_CPU_NAME": "haswell",
              "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
RUNS = ("gh", "gh_k6", "gh_no_map")


def frames(bag: Path, seconds: float):
    """(raster, [(stamp_ns, [ObjectState, ...]), ...]) of the bag's first ``seconds``."""
    from msg_adapters.odometry import odometry_cdr_to_state
    from recog_ros.data.bag import iter_bag_messages, read_bag, TOPIC_OBJECTS
    _, raster = read_bag(bag)
    grouped: dict[int, list] = {}
    first = None
    for _, _, log_ns, raw, _ in iter_bag_messages(bag, (TOPIC_OBJECTS,)):
        first = log_ns if first is None else first
        if log_ns - first > seconds * 1e9:
            break
        grouped.setdefault(log_ns, []).append(odometry_cdr_to_state(bytes(raw)))
    return raster, sorted(grouped.items())


def replay(run: str, raster, cycles) -> list:
    """Return every result of one run, in order: the predictor fed as the tick loop feeds it."""
    import torch

    from recog_ros.model.checkpoint import load_checkpoint, PACKAGED_MODES, PACKAGED_SINGLE
    from recog_ros.predictor.factory import start_predictor
    from recog_ros.predictor.input_clock import InputClock
    from recog_ros.predictor.parameters import Settings

    torch.set_num_threads(1)
    model, _ = load_checkpoint(PACKAGED_MODES if run == "gh_k6" else PACKAGED_SINGLE)
    settings = Settings(inference_threads=1, model_choice=False)  # the tick alone, one model
    now = [0.0]  # steady time is the bag's: each message arrives at its stamp
    core = start_predictor(settings, None if run == "gh_no_map" else raster, model,
                           configure_threads=False, clock=InputClock(lambda: now[0])).predictor
    results = []
    try:
        for stamp_ns, states in cycles:
            now[0] = stamp_ns / 1e9
            for s in states:
                core.observe(s.label, s.agent_type, s.stamp_ns, s.x, s.y, s.vx, s.vy, s.yaw,
                             stamp_ns, now[0])
            while (result := core.tick()) is not None:
                results.append(result)
                core.score_pending()
    finally:
        core.close()
    return results


def arrays(run: str, results: list) -> dict[str, np.ndarray]:
    """Keep the numbers of one run's results, flattened over the updates."""
    counts = np.array([len(r.labels) for r in results], np.int64)
    out = {f"{run}/stamps": np.array([r.stamp_ns for r in results], np.int64),
           f"{run}/objects": counts,
           f"{run}/labels": np.array([label for r in results for label in r.labels]),
           f"{run}/reasons": np.concatenate([r.reason for r in results]).astype(np.int8),
           f"{run}/paths": np.concatenate([r.paths[:, POINTS] for r in results])}
    if all(r.modes.shape[1] == 1 for r in results):  # one mode each: the paths say it all
        return out
    kept = results[::MODE_UPDATE_STRIDE]
    modes = [(r.modes, r.mode_probabilities, r.mode_counts) for r in kept]
    out.update({f"{run}/mode_objects": np.array([len(r.labels) for r in kept], np.int64),
                f"{run}/modes": np.concatenate([m[0][:, :, POINTS] for m in modes]),
                f"{run}/mode_probabilities": np.concatenate([m[1] for m in modes]),
                f"{run}/mode_counts": np.concatenate([m[2] for m in modes]).astype(np.int64)})
    return out


def golden_arrays(bag: Path = BAG, seconds: float = SECONDS) -> dict[str, np.ndarray]:
    raster, cycles = frames(bag, seconds)
    out = {"generated_on": np.array(cpu_model())}
    for run in RUNS:
        out.update(arrays(run, replay(run, raster, cycles)))
    return out


def cpu_model() -> str:
    """Name the first processor's model (``/proc/cpuinfo``), or the platform."""
    import platform
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def pinned_environment() -> dict[str, str]:
    """Return this process's environment with ``PINNED_ENV`` on top, the project importable."""
    return {**os.environ, **PINNED_ENV,
            "PYTHONPATH": os.pathsep.join([str(ROOT), str(Path(__file__).parents[1])])}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument("--out", type=Path, required=True, help=".npz to write")
    args = parser.parse_args(argv)
    missing = {k: v for k, v in PINNED_ENV.items() if os.environ.get(k) != v}
    if missing:
        print(f"run with the pinned environment: {missing}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **golden_arrays())
    return 0


if __name__ == "__main__":
    sys.exit(main())
