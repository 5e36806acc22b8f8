"""`recog bench` end to end on a tiny load: the documented JSON layout and the reference rows."""
from __future__ import annotations

import json
import threading

import pytest
from recog_ros.model.network import ModelConfig, ReCoG
from recog_ros.tools.bench import cpu_description, format_table, gru_gflop, run_bench, sgemm_gflops
import torch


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
        assert set(row["breakdown_ms"]) == {"observe_ms", "buffers_ms", "graph_ms", "map_ms",
                                            "forward_ms", "message_ms", "score_ms"}
        assert 0 < row["p50_ms"] <= row["p95_ms"] <= row["p99_ms"]
        assert row["naive_p95_ms"] > 0 and row["reference"]["p50_ms"] > 0
        assert row["one_forward"]["p50_ms"] > 0
        assert row["interleaved"]["p50_ms"] > 0
        # the host's speed at the forward pass's products, and the floor they set
        assert row["sgemm_gflops"]["before"] > 0 and row["sgemm_gflops"]["after"] > 0
        assert row["gru_floor_ms"] > 0  # under forward_ms unless the host stalls in a probe
    assert written["eval_samples_per_s"] > 0
    assert written["machine"]["cpu_model"] and written["machine"]["cpu_count"] >= 1
    table = format_table(written)
    assert "| 25 |" in table and "reference p50 ms" in table and "one forward p95 ms" in table
    assert "allocator:" in table and "inference: 2 thread(s)" in table
    assert f"CPU: {written['machine']['cpu_model']}" in table
    assert "sgemm GF/s" in table and "GRU floor" in table


def test_gru_arithmetic_counts_the_encoder_rows_and_the_decoder_steps():
    model = ReCoG(ModelConfig())  # the paper's sizes: embed 64, hidden 64 / 128, Th 30, Tf 50
    encoder_row = 2 * 30 * (64 + 64) * 3 * 64
    decoder_target = 2 * (128 * 3 * 128 + 50 * 3 * 128 * 3 * 128)
    assert gru_gflop(model, 1, 1) * 1e9 == pytest.approx(encoder_row + decoder_target)
    assert gru_gflop(model, 50, 234) * 1e9 == pytest.approx(
        234 * encoder_row + 50 * decoder_target)
    lstm = ReCoG(ModelConfig(rnn="lstm", variant="R", tf=30))
    assert gru_gflop(lstm, 2, 2) * 1e9 == pytest.approx(
        2 * 2 * 30 * 128 * 4 * 64 + 2 * 2 * (64 * 4 * 128 + 30 * 3 * 128 * 4 * 128))


def test_sgemm_probe_rates_the_products_of_every_thread(monkeypatch):
    """The rate counts what every thread multiplied, and the threads multiply at once."""
    calls, threads_seen, lock = [], set(), threading.Lock()
    mm = torch.mm

    def counted(a, b, out):
        with lock:
            calls.append(a.shape + b.shape[1:])
            threads_seen.add(threading.get_ident())
        return mm(a, b, out=out)

    monkeypatch.setattr(torch, "mm", counted)
    rate = sgemm_gflops(2, products=300, repeats=3)
    assert len(calls) == 50 + 3 * 2 * 300 and set(calls) == {(25, 128, 768)}
    assert len(threads_seen) >= 2  # the warm-up's thread, then the pool's
    assert 0 < rate < 1e5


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
