"""
The arithmetic floor under a tick: the GRU matrix products a prepared model runs, timed alone.

Most of a tick's forward pass is the GRU products of the history encoder and the decoder. Run
with the tick's own shapes and counts (each shard's targets and vehicle rows, Th and Tf steps,
the products the kernels really make: none for a zero state), through the kernels' own BLAS
(``blas.matmul``), on as many threads at once as the tick runs shards, they take a time no
implementation of this network can go below on this host at that moment. ``recog bench`` states
the tick's latency against it (docs/benchmarks.md), measured beside each row because a shared
host's speed changes within minutes. A bench instrument, not part of the node.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
import time

from numba.typed import List
import numpy as np

from ...accel.blas import jit, matmul
from ...model.network import ReCoG


def product_shapes(model: ReCoG, targets: int, rows: int) -> list[tuple[int, int, int, int]]:
    """
    (m, k, n, count): the GRU products of one shard of ``targets`` targets and ``rows`` rows.

    Sizes come from the model's RNN modules. Encoder: Emb and the input projection over all
    Th x rows at once, then Th - 1 recurrent products (the first state is zero); decoder: layer
    1's input projection once (its input is the same at every step), then per step layer 1's
    recurrent and layer 2's input product as one, and layer 2's recurrent product from the
    second step on.
    """
    c, enc, dec = model.config, model.encoder, model.decoder
    gates_enc, gates_dec = enc.weight_ih_l0.shape[0], dec.weight_ih_l0.shape[0]
    embed_in = model.embed.in_features
    return [(c.th * rows, embed_in, enc.input_size, 1),
            (c.th * rows, enc.input_size, gates_enc, 1),
            (rows, enc.hidden_size, gates_enc, c.th - 1),
            (targets, dec.input_size, gates_dec, 1),
            (targets, dec.hidden_size, 2 * gates_dec, c.tf),
            (targets, dec.hidden_size, gates_dec, c.tf - 1)]


#: which of ``product_shapes`` belong to which stage
PARTS = {"encoder": slice(0, 3), "decoder": slice(3, 6)}


def _part_shapes(model: ReCoG, targets: int, rows: int, part: str | None):
    """``product_shapes``, or those of one of ``PARTS``."""
    shapes = product_shapes(model, targets, rows)
    return shapes if part is None else shapes[PARTS[part]]


def gru_gflop(model: ReCoG, shards: list[tuple[int, int]], part: str | None = None) -> float:
    """GFLOP of the GRU products (of ``part``) of a tick cut into ``shards`` of (targets, rows)."""
    return 2.0 * sum(m * k * n * count for targets, rows in shards
                     for m, k, n, count in _part_shapes(model, targets, rows, part)) / 1e9


@jit
def _run_products(lefts, rights, outs, counts):
    for p in range(len(counts)):
        for _ in range(counts[p]):
            matmul(lefts[p], rights[p], outs[p])


class ProductFloor:
    """The GRU products of one tick's shards, ready to be timed (see the module)."""

    def __init__(self, model: ReCoG, shards: list[tuple[int, int]], seed: int = 0,
                 part: str | None = None):
        """``part`` ``encoder`` or ``decoder`` keeps that stage's products only (``PARTS``)."""
        rng = np.random.default_rng(seed)
        self.shards = shards
        self.gflop = gru_gflop(model, shards, part)
        self._operands = []
        for targets, rows in shards:
            operands = (List(), List(), List(), [])
            for m, k, n, count in _part_shapes(model, targets, rows, part):
                # values of activations' size: no denormals, as in the model
                operands[0].append((0.1 * rng.standard_normal((max(m, 1), k))).astype(np.float32))
                operands[1].append((0.1 * rng.standard_normal((k, n))).astype(np.float32))
                operands[2].append(np.empty((max(m, 1), n), np.float32))
                operands[3].append(count if m else 0)
            self._operands.append(operands[:3] + (np.array(operands[3], np.int64),))

    def _once(self, pool: ThreadPoolExecutor | None) -> float:
        t0 = time.perf_counter()
        if pool is None:
            _run_products(*self._operands[0])
        else:
            list(pool.map(lambda operands: _run_products(*operands), self._operands))
        return (time.perf_counter() - t0) * 1e3

    def measure(self, repeats: int = 15) -> float:
        """Median milliseconds of all shards' products, each shard on its own thread at once."""
        pool = ThreadPoolExecutor(len(self.shards)) if len(self.shards) > 1 else None
        try:
            self._once(pool)  # compiles, and warms the caches
            return float(np.median([self._once(pool) for _ in range(repeats)]))
        finally:
            if pool is not None:
                pool.shutdown()
