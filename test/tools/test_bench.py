"""`recog bench` end to end on a tiny load: the documented JSON layout and the reference rows."""
from __future__ import annotations

import json

import pytest
from recog_ros.tools.bench import (add_ratios, beyond_products, cpu_description, format_table,
                                   run_bench, TARGETS)
import torch


@pytest.mark.slow
def test_bench_writes_the_documented_json(tmp_path):
    path = tmp_path / "bench.json"
    threads = torch.get_num_threads()
    result = run_bench([4, 25], ticks=3, device="cpu", naive_ticks=1, json_path=path,
                       compare_reference=True, inference_threads=2)
    assert torch.get_num_threads() == threads  # the caller's torch setting is restored
    written = json.loads(path.read_text())
    assert written == json.loads(json.dumps(result))
    assert [row["vehicles"] for row in written["ticks"]] == [4, 25]
    for row in written["ticks"]:
        assert {"vehicles", "p50_ms", "p95_ms", "p99_ms", "naive_p95_ms", "peak_rss_mb",
                "breakdown_ms"} <= set(row)
        assert set(row["breakdown_ms"]) == {
            "observe_ms", "buffers_ms", "graph_ms", "map_ms", "forward_ms", "message_ms",
            "score_ms", "forward_shard_inputs_ms", "forward_encoder_ms", "forward_map_encoder_ms",
            "forward_graph_part_ms", "forward_decoder_ms"}
        assert row["breakdown_ms"]["forward_decoder_ms"] > 0
        assert set(row["stage_floors_ms"]) == {"encoder", "decoder"}
        assert "decoder" in row["beyond_products_ms"]
        assert 0 < row["p50_ms"] <= row["p95_ms"] <= row["p99_ms"]
        assert row["naive_p95_ms"] > 0 and row["reference"]["p50_ms"] > 0
        assert row["one_forward"]["p50_ms"] > 0
        assert row["interleaved"]["p50_ms"] > 0
        # the floor of the tick's own products, measured twice beside the row, and the ratios
        assert len(row["floor_runs_ms"]) == 2 and row["floor_ms"] > 0 and row["gru_gflop"] > 0
        assert sum(targets for targets, _ in row["shards"]) == row["vehicles"]
        assert len(row["shards"]) == (2 if row["vehicles"] >= 16 else 1)
        assert row["p95_vs_floor"] == round(row["p95_ms"] / row["floor_ms"], 2)
        assert row["speedup_vs_reference"] == round(
            row["reference"]["p95_ms"] / row["interleaved"]["p95_ms"], 2)
        assert len(row["verdicts"]) == 2
    assert written["eval_samples_per_s"] > 0
    assert written["machine"]["cpu_model"] and written["machine"]["cpu_count"] >= 1
    table = format_table(written)
    assert "| 25 |" in table and "reference p50 ms" in table and "one forward p95 ms" in table
    assert "allocator:" in table and "inference: 2 thread(s)" in table
    assert f"CPU: {written['machine']['cpu_model']}" in table
    assert "floor ms" in table and "p95 / floor" in table
    assert "25 vehicles: p95 " in table and "faster than the eager reference" in table


@pytest.mark.slow
def test_k_mode_checkpoints_get_a_column_each_against_the_main_one(tmp_path):
    """--compare-modes: the same ticks, taking turns, p95 against the main checkpoint's."""
    from recog_ros.model.checkpoint import PACKAGED_SINGLE, save_checkpoint
    from recog_ros.model.network import ModelConfig, ReCoG
    paths = []
    for decoder in ("heads", "embedding"):
        paths.append(tmp_path / f"k3_{decoder}.pt")
        save_checkpoint(paths[-1], ReCoG(ModelConfig(modes=3, mode_decoder=decoder)), {})
    result = run_bench([12], ticks=3, device="cpu", naive_ticks=0, compare_modes=tuple(paths),
                       inference_threads=1, checkpoint=PACKAGED_SINGLE)
    columns = result["ticks"][0]["modes"]
    assert list(columns) == ["K=1", "K=3 heads", "K=3 embedding"]
    for name in ("K=3 heads", "K=3 embedding"):
        column = columns[name]
        assert column["p95_ms"] > 0
        assert column["p95_vs_single"] == round(column["p95_ms"] / columns["K=1"]["p95_ms"], 2)
    table = format_table(result)
    assert "K=3 heads p95 ms" in table and "K=3 embedding / first" in table
    assert all(column["modes_message_bytes"] > 0 for column in columns.values())
    assert "K=3 heads modes message (KB)" in table
    assert sum("the K=1 tick's" in verdict for verdict in result["ticks"][0]["verdicts"]) == 2


def _row(p95: float, forward: float, reference_p95: float) -> dict:
    breakdown = {"observe_ms": 1.0, "buffers_ms": 0.5, "graph_ms": 0.5, "map_ms": 0.2,
                 "forward_ms": forward, "message_ms": 0.3, "score_ms": 5.0}
    return {"p95_ms": p95, "breakdown_ms": breakdown,
            "interleaved": {"p50_ms": p95 - 1, "p95_ms": p95, "forward_ms": forward},
            "reference": {"p50_ms": reference_p95 - 1, "p95_ms": reference_p95}}


def test_the_ratios_say_met_or_by_how_much_and_which_stage_costs_it():
    met = _row(p95=12.0, forward=10.0, reference_p95=40.0)
    add_ratios(met, [9.5, 10.5], 0.5)
    assert met["floor_ms"] == 10.0 and met["p95_vs_floor"] == 1.2
    assert met["speedup_vs_reference"] == round(40.0 / 12.0, 2)
    assert met["verdicts"][0].endswith("met") and met["verdicts"][1].endswith("met")
    missed = _row(p95=20.0, forward=17.0, reference_p95=30.0)
    add_ratios(missed, [10.0], 0.5)
    floor_verdict, reference_verdict = missed["verdicts"]
    limit = TARGETS["p95_vs_floor"]
    assert f"missed by {20.0 - limit * 10.0:.2f} ms" in floor_verdict
    assert "forward 7.00 ms" in floor_verdict  # forward beyond the products, not score
    assert "missed" in reference_verdict and "1.5x" in reference_verdict
    unmeasured = {"p95_ms": 3.0, "breakdown_ms": {}}
    add_ratios(unmeasured, [], None)
    assert unmeasured["floor_ms"] is None and unmeasured["verdicts"] == []


def test_cpu_description_reads_model_and_instruction_sets(tmp_path):
    cpuinfo = tmp_path / "cpuinfo"
    processor = ("processor\t: {k}\nmodel name\t: Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz\n"
                 "flags\t\t: fpu sse2 avx2 avx512f avx512_bf16 amx_tile amx_bf16\n\n")
    cpuinfo.write_text(processor.format(k=0) + processor.format(k=1))
    described = cpu_description(cpuinfo)
    assert described["cpu_model"] == "Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz"
    assert described["cpu_features"] == ["avx2", "avx512f", "avx512_bf16", "amx_bf16"]
    # a CPU without AVX-512 (and a missing file: the platform's name, no features)
    cpuinfo.write_text("model name\t: AMD EPYC 7B12\nflags\t\t: sse2 avx2\n")
    assert cpu_description(cpuinfo)["cpu_features"] == ["avx2"]
    assert cpu_description(tmp_path / "missing")["cpu_features"] == []


def test_the_stages_beyond_their_products_name_the_costly_one():
    row = _row(p95=20.0, forward=15.0, reference_p95=60.0)
    row["breakdown_ms"].update({"forward_shard_inputs_ms": 1.0, "forward_encoder_ms": 4.0,
                                "forward_map_encoder_ms": 1.5, "forward_graph_part_ms": 0.5,
                                "forward_decoder_ms": 7.0})
    beyond = beyond_products(row, {"encoder": 3.0, "decoder": 4.0})
    assert beyond["encoder"] == 1.0 and beyond["decoder"] == 3.0
    assert beyond["forward, other shards and hand-over"] == 15.0 - 14.0
    add_ratios(row, [10.0], 0.5, {"encoder": 3.0, "decoder": 4.0})
    assert "costing most beyond the products: decoder 3.00 ms" in row["verdicts"][0]


@pytest.mark.slow
def test_adapt_and_choice_time_the_ticks_with_the_worker_and_the_shadow(tmp_path):
    """`--adapt` starts the node's own worker on the scene; `--choice` runs GR in the shadow."""
    result = run_bench([25], ticks=3, device="cpu", naive_ticks=0, adapt=True, choice=True,
                       inference_threads=1)
    row = result["ticks"][0]
    assert row["adaptation"]["alone"]["p95_ms"] > 0 and row["adaptation"]["training"]["p95_ms"] > 0
    assert row["adaptation"]["p95_training_vs_alone"] > 0
    # learning runs the start's shadow after the output (a learnt model judged against it)
    learning = row["adaptation"]
    assert learning["training"]["after_output_ms"] > learning["alone"]["after_output_ms"]
    assert row["choice"]["off"]["p95_ms"] > 0 and row["choice"]["on"]["p95_ms"] > 0
    # the shadow runs after the output: it is in what the core does then, not in the latency
    assert row["choice"]["on"]["after_output_ms"] > row["choice"]["off"]["after_output_ms"]
    verdicts = " ".join(row["verdicts"])
    assert "while learning (the worker training, the start's shadow)" in verdicts
    assert "model choice on" in verdicts
