"""The arithmetic floor: the tick's own GRU products, counted and timed."""
from __future__ import annotations

import pytest
from recog_ros.model.network import ModelConfig, ReCoG
from recog_ros.tools.bench import floor
from recog_ros.tools.bench.floor import gru_gflop, product_shapes, ProductFloor


def test_the_products_are_those_the_kernels_run():
    """The paper's sizes: embed 64, hidden 64 / 128, Th 30, Tf 50, d4 inputs."""
    model = ReCoG(ModelConfig())
    encoder_row = 30 * 4 * 64 + 30 * 64 * 192 + 29 * 64 * 192   # Emb, projection, steps 2..30
    decoder_target = 128 * 384 + 50 * 128 * 768 + 49 * 128 * 384
    assert gru_gflop(model, [(1, 1)]) * 1e9 == pytest.approx(2 * (encoder_row + decoder_target))
    assert gru_gflop(model, [(25, 117), (25, 123)]) * 1e9 == pytest.approx(
        2 * (240 * encoder_row + 50 * decoder_target))
    shapes = product_shapes(model, 25, 117)
    assert (117, 64, 192, 29) in shapes and (25, 128, 768, 50) in shapes


def test_each_shard_runs_on_its_own_thread_and_is_timed(monkeypatch):
    model = ReCoG(ModelConfig(th=6, tf=5))
    calls = []
    run = floor._run_products

    def counted(*operands):
        calls.append(operands[0][0].shape)
        return run(*operands)

    monkeypatch.setattr(floor, "_run_products", counted)
    products = ProductFloor(model, [(8, 20), (9, 30)])
    assert products.gflop == gru_gflop(model, [(8, 20), (9, 30)])
    assert products.measure(repeats=3) > 0
    # a warm-up and three timed runs, each of both shards (Emb over Th x rows first)
    assert sorted(calls) == sorted([(6 * 20, 4), (6 * 30, 4)] * 4)
    assert ProductFloor(model, [(0, 0)]).measure(repeats=2) >= 0  # an empty shard
