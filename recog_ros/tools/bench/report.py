"""
The bench's report: the ratios ``docs/benchmarks.md`` holds the tick to, verdicts, the tables.

Every figure is a ratio measured in one run (against the floor of the tick's own products,
against the eager reference, K modes against one), and every table names the CPU it ran on.
"""
from __future__ import annotations

import os
from pathlib import Path
import platform

import numpy as np

from ...predictor.forward import SHARD_STAGES

#: instruction sets that decide which kernels and engines are fast (docs/benchmarks.md)
CPU_FEATURES = ("avx2", "avx512f", "avx512_vnni", "avx512_bf16", "amx_bf16")
#: what docs/benchmarks.md holds the tick to, as ratios measured in one run: p95 at most this
#: many times the floor of the tick's own products, and at least this many times faster than
#: the eager reference's p95
TARGETS = {"p95_vs_floor": 1.3, "speedup_vs_reference": 3.0, "p95_training_vs_alone": 1.25,
           "p95_modes_vs_single": 1.3, "p95_choice_vs_alone": 1.25}


def cpu_description(cpuinfo: Path = Path("/proc/cpuinfo")) -> dict:
    """
    Return the CPU's model name, core count and which of ``CPU_FEATURES`` it has.

    Hosts of the same nominal size differ by CPU generation (with and without AMX, say), and the
    tick's latency with them; the bench JSON records which one ran.
    """
    found = {}
    try:
        text = cpuinfo.read_text()
    except OSError:
        text = ""
    for line in text.splitlines():  # the first processor's entries
        key, _, value = (part.strip() for part in line.partition(":"))
        if key in ("model name", "flags"):
            found.setdefault(key, value)
    flags = set(found.get("flags", "").split())
    return {"cpu_model": found.get("model name") or platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "cpu_features": [f for f in CPU_FEATURES if f in flags]}


def beyond_products(row: dict, stage_floors: dict[str, float]) -> dict[str, float]:
    """
    Milliseconds each stage of the tick spends beyond the GRU products it must run (medians).

    The encoder and decoder of shard 0 less their products' floor (``stage_floors``); the map
    encoder, graph part and shard inputs whole (they hold no GRU products); the rest of the
    forward pass (the other shards, the threads' hand-over); the stages outside it.
    """
    b = row["breakdown_ms"]
    beyond = {"buffers": b.get("buffers_ms", 0.0), "graph": b.get("graph_ms", 0.0),
              "map": b.get("map_ms", 0.0), "message": b.get("message_ms", 0.0)}
    shard = {name[:-3]: b.get(f"forward_{name}", 0.0) for name in SHARD_STAGES}
    if not any(shard.values()):  # a runner that does not time its stages
        return {**beyond, "forward": b.get("forward_ms", 0.0) - sum(stage_floors.values())}
    beyond.update({"encoder": shard["encoder"] - stage_floors.get("encoder", 0.0),
                   "decoder": shard["decoder"] - stage_floors.get("decoder", 0.0),
                   "map encoder": shard["map_encoder"], "graph part": shard["graph_part"],
                   "shard inputs": shard["shard_inputs"],
                   "forward, other shards and hand-over": b.get("forward_ms", 0.0)
                   - sum(shard.values())})
    return beyond


def add_ratios(row: dict, floors_ms: list[float], gflop: float | None,
               stage_floors: dict[str, float] | None = None) -> None:
    """
    Add the floor and the ratios of ``TARGETS`` to a row, and which stage costs a miss.

    ``floors_ms``: the floor measured beside the row (``floor``), ``gflop`` its arithmetic,
    ``stage_floors`` the encoder's and the decoder's products alone.
    """
    stage_floors = stage_floors or {}
    row["stage_floors_ms"] = {k: round(v, 2) for k, v in stage_floors.items()}
    row["gru_gflop"] = None if gflop is None else round(gflop, 4)
    row["floor_runs_ms"] = [round(f, 2) for f in floors_ms]
    floor = round(float(np.mean(floors_ms)), 2) if floors_ms else None
    row["floor_ms"] = floor
    row["p95_vs_floor"] = None if floor is None else round(row["p95_ms"] / floor, 2)
    if "interleaved" in row:
        node, reference = row["interleaved"], row["reference"]
        node["p95_vs_floor"] = None if floor is None else round(node["p95_ms"] / floor, 2)
        row["speedup_vs_reference"] = round(reference["p95_ms"] / node["p95_ms"], 2)
    verdicts = []
    if floor is not None:
        verdicts.append(_floor_verdict(row, floor, stage_floors or {"all": floor}))
    if "speedup_vs_reference" in row:
        verdicts.append(_reference_verdict(row))
    row["verdicts"] = verdicts


def _floor_verdict(row: dict, floor: float, stage_floors: dict[str, float]) -> str:
    ratio, limit = row["p95_vs_floor"], TARGETS["p95_vs_floor"]
    beyond = beyond_products(row, stage_floors)
    row["beyond_products_ms"] = {k: round(v, 2) for k, v in beyond.items()}
    worst = max(beyond, key=beyond.get)
    return (f"p95 {row['p95_ms']} ms = {ratio}x the floor {row['floor_ms']} ms (target <= "
            f"{limit}x): " + ("met" if ratio <= limit else
                              f"missed by {row['p95_ms'] - limit * floor:.2f} ms; the stage "
                              f"costing most beyond the products: {worst} "
                              f"{beyond[worst]:.2f} ms (median)"))


def _reference_verdict(row: dict) -> str:
    speedup, limit = row["speedup_vs_reference"], TARGETS["speedup_vs_reference"]
    node, reference = row["interleaved"], row["reference"]
    return (f"{speedup}x faster than the eager reference at p95 (interleaved {node['p95_ms']} "
            f"vs {reference['p95_ms']} ms; target >= {limit}x): " + (
                "met" if speedup >= limit else
                f"missed: {limit}x needs p95 <= {reference['p95_ms'] / limit:.2f} ms, "
                f"{node['p95_ms'] - reference['p95_ms'] / limit:.2f} ms less; the forward pass "
                f"is {node['forward_ms']} of the {node['p50_ms']} ms p50"))


def _main_table(rows: list[dict]) -> list[str]:
    lines = ["| vehicles | p50 ms | p95 ms | p99 ms | unbatched p95 ms | speed-up | peak RSS MB | "
             "observe | buffers | graph | map | forward | message | score | floor ms | "
             "p95 / floor |", "|" + "---|" * 16]
    for r in rows:
        b = r["breakdown_ms"]
        naive, speedup = ("-", "-") if r["speedup_p95"] is None else (r["naive_p95_ms"],
                                                                      f"{r['speedup_p95']}x")
        lines.append(f"| {r['vehicles']} | {r['p50_ms']} | {r['p95_ms']} | {r['p99_ms']} | "
                     f"{naive} | "
                     f"{speedup} | {r['peak_rss_mb']} | {b['observe_ms']} | {b['buffers_ms']} | "
                     f"{b['graph_ms']} | {b['map_ms']} | {b['forward_ms']} | {b['message_ms']} | "
                     f"{b['score_ms']} | {r.get('floor_ms') or '-'} | "
                     f"{r.get('p95_vs_floor') or '-'} |")
    return lines


def _reference_table(rows: list[dict]) -> list[str]:
    lines = ["", "| vehicles | p50 ms | p95 ms | one forward p50 ms | one forward p95 ms | "
             "reference p50 ms | reference p95 ms | forward ms | one forward ms | "
             "reference forward ms |", "|" + "---|" * 10]
    for r in rows:
        node, ref, one = r["interleaved"], r["reference"], r.get("one_forward", {})
        lines.append(f"| {r['vehicles']} | {node['p50_ms']} | {node['p95_ms']} | "
                     f"{one.get('p50_ms', '-')} | "
                     f"{one.get('p95_ms', '-')} | {ref['p50_ms']} | {ref['p95_ms']} | "
                     f"{node['forward_ms']} | {one.get('forward_ms', '-')} | "
                     f"{ref['forward_ms']} |")
    return lines


def _engine_table(rows: list[dict]) -> list[str]:
    lines = ["", "| vehicles | engine | p50 ms | p95 ms | p99 ms | forward ms |",
             "|" + "---|" * 6]
    for r in rows:
        for name, e in r["engines"].items():
            ran = name if e["ran"] == name else f"{name} (ran {e['ran']})"
            lines.append(f"| {r['vehicles']} | {ran} | {e['p50_ms']} | {e['p95_ms']} | "
                         f"{e['p99_ms']} | {e['forward_ms']} |")
    return lines


def _turns_table(rows: list[dict], key: str, turns: tuple[str, str], labels: list[str],
                 ratio: str, extra=None) -> list[str]:
    """Two variants timed in turns: p50 and p95 of each, their p95 ratio, ``extra``'s cell."""
    header = ["vehicles", *labels]
    lines = ["", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        part = r[key]
        first, second = (part[turn] for turn in turns)
        cells = [r["vehicles"], first["p50_ms"], first["p95_ms"], second["p50_ms"],
                 second["p95_ms"], f"{part[ratio]}x"] + ([extra(part)] if extra else [])
        lines.append("| " + " | ".join(str(cell) for cell in cells) + " |")
    return lines


def _adaptation_table(rows: list[dict]) -> list[str]:
    return _turns_table(rows, "adaptation", ("alone", "training"), [
        "not learning p50 ms", "p95 ms", "learning (worker, start's shadow) p50 ms", "p95 ms",
        "p95 learning / not", "after the output, not / learning (median ms)"],
        "p95_training_vs_alone",
        lambda c: f"{c['alone']['after_output_ms']} / {c['training']['after_output_ms']}")


def _choice_table(rows: list[dict]) -> list[str]:
    return _turns_table(rows, "choice", ("off", "on"), [
        "choice off p50 ms", "off p95 ms", "choice on p50 ms", "on p95 ms", "p95 on / off",
        "after the output, off / on (median ms)"], "p95_choice_vs_alone",
        lambda c: f"{c['off']['after_output_ms']} / {c['on']['after_output_ms']}")


def _modes_table(rows: list[dict]) -> list[str]:
    names = list(dict.fromkeys(name for r in rows for name in r["modes"]))
    lines = ["", "| vehicles | " + " | ".join(f"{name} p95 ms" for name in names)
             + " | " + " | ".join(f"{name} / first" for name in names[1:]) + " | "
             + " | ".join(f"{name} modes message (KB)" for name in names) + " |",
             "|" + "---|" * (3 * len(names))]
    for r in rows:
        columns = r["modes"]
        lines.append(f"| {r['vehicles']} | " + " | ".join(
            str(columns[name]["p95_ms"]) if name in columns else "-" for name in names)
            + " | " + " | ".join(f"{columns[name]['p95_vs_single']}x" if name in columns
                                 else "-" for name in names[1:]) + " | "
            + " | ".join(f"{columns[name]['modes_message_bytes'] / 1000:.1f}" if name in columns
                         else "-" for name in names) + " |")
    return lines


def _footer(result: dict) -> list[str]:
    machine = result["machine"]
    lines = [f"\noffline evaluation throughput: {result['eval_samples_per_s']} samples/s "
             f"(torch at {machine.get('eval_torch_threads', '?')} threads)",
             f"engine of the main table: {machine.get('engine', '?')}"]
    features = ", ".join(machine.get("cpu_features", [])) or "none of " + ", ".join(CPU_FEATURES)
    lines.append(f"CPU: {machine.get('cpu_model', machine['cpu'])}, {machine.get('cpu_count')} "
                 f"cores ({features})")
    if any(r.get("floor_ms") for r in result["ticks"]):
        lines.append("floor: the last tick's own GRU products alone, its shards' shapes and "
                     "counts on as many threads at once, through the kernels' BLAS (median, "
                     "after the row's ticks and after its compared passes)")
    for r in result["ticks"]:
        lines += [f"{r['vehicles']} vehicles: {verdict}" for verdict in r.get("verdicts", [])]
    lines.append(f"{machine['cpu']}, torch {machine['torch']} on {machine['device']}; "
                 f"{machine.get('inference', '')}; {machine['allocator']}; "
                 f"{machine.get('gru_kernels', '')}")
    return lines


def format_table(result: dict) -> str:
    """Write the bench's result as markdown tables, its verdicts and the machine it ran on."""
    rows = result["ticks"]
    lines = _main_table(rows)
    for key, table in (("reference", _reference_table), ("engines", _engine_table),
                       ("adaptation", _adaptation_table), ("choice", _choice_table),
                       ("modes", _modes_table)):
        chosen = [r for r in rows if key in r]
        if chosen:
            lines += table(chosen)
    return "\n".join(lines + _footer(result))
