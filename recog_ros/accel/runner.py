"""
A loaded ReCoG prepared once for inference: the network's stages on the compiled kernels.

Training and evaluation code calls the network (``ReCoG.forward``); the node, ``recog eval`` and
the bench call a runner: :class:`PreparedModel` here, or one of ``engines``. PreparedModel runs
the network's own stages and, on the CPU, swaps four of them for kernels
(:class:`settings.KernelSettings` turns each one off):

- the history encoder's and the decoder's GRU step loops run compiled (``gru_kernels``); the
  decoder's input is the same at every step, so layer 1's input product is computed once; a
  K-mode model's decoder rows (``ReCoG.decoder_rows``: B, or K x B with mode embeddings) run as
  one batch, and its mode scores are the network's own small head;
- the graph part (both GAT layers and FC3) is one compiled call over ReCoG's star graphs that
  releases the GIL (``graph_kernels``);
- each eval-mode BatchNorm of the map encoder is folded into the next layer's weights, and its
  first convolution runs over the patches' lit pixels only while few are lit (``map_kernels``);
  ``graph.patches`` may then be ``LitPatches``, the lit-pixel lists the node crops straight
  from the raster (``data.lit_crops``), which never become dense arrays.

The weight layouts these need are built once (``weights``), when the model is prepared, not on
every call: prepare again after changing weights. On CUDA, with LSTM models, or with GAT layers
of several heads the network's own modules run for the stages the kernels do not cover.
"""
from __future__ import annotations

import threading
import time

import torch
from torch.nn import functional as F
from torch_geometric.data import Batch

from . import gru_kernels, map_kernels, weights
from .blas import tensor_kernel_array
from .graph_kernels import graph_part
from .settings import KernelSettings
from ..common.lit_patches import LitPatches
from ..model.network import LEAKY_SLOPE, ReCoG


#: the stages whose times ``PreparedModel.stage_ms`` reports
STAGES = ("encoder_ms", "map_encoder_ms", "graph_part_ms", "decoder_ms")


def compiled_graph_applies(model: ReCoG) -> bool:
    """Whether ``graph_kernels`` computes the model's graph part: one-head GAT layers."""
    c = model.config
    return (c.variant in ("GR", "GH") and c.gnn == "gat" and c.gat_heads == 1
            and not any(getattr(weights.stage(model, name), "residual", False)
                        for name in ("gnn1", "gnn2")))


class GraphStage:
    """
    The graph part of a model on the CPU: the compiled kernel where it applies, else PyG.

    Shared by every runner whose dense stages run elsewhere (``engines``), so that each engine
    has one implementation of the graph part.
    """

    def __init__(self, model: ReCoG, settings: KernelSettings):
        self.model = model
        on_cpu = next(model.parameters()).device.type == "cpu"
        self.compiled = (settings.compiled_graph and on_cpu and compiled_graph_applies(model))
        self._weights = weights.graph_part(model, LEAKY_SLOPE) if self.compiled else None
        #: whether a runner with this graph part may take a lean ``graph.StarGraph`` batch
        self.reads_star_graph = self.compiled or model.config.variant == "R"

    def describe(self) -> str:
        if self.model.config.variant == "R":
            return "none"
        return "compiled star attention" if self.compiled else "torch_geometric"

    def __call__(self, graph, features: torch.Tensor,
                 map_features: torch.Tensor | None) -> torch.Tensor:
        """(B, decoder input) per target: ``ReCoG.interact``'s numbers."""
        if not self.compiled:
            return self.model.interact(graph, features, map_features)
        return torch.from_numpy(graph_part(
            self._weights, features.numpy(),
            None if map_features is None else map_features.numpy(),
            graph.target_vehicle.numpy(), graph.neighbour_counts.numpy()))


class PreparedModel:
    """``model`` in eval mode with its inference weight layouts built once (see the module)."""

    engine = "torch"

    def __init__(self, model: ReCoG, settings: KernelSettings = KernelSettings()):
        self.model = model.eval()
        self.config = model.config
        self.settings = settings
        self._local = threading.local()  # each calling thread's last stage times
        on_cpu = next(model.parameters()).device.type == "cpu"
        self.gru_kernels = on_cpu and self.config.rnn == "gru" and settings.compiled_gru
        self.folded_map = on_cpu and self.config.variant == "GH"
        with torch.no_grad():
            self.graph = GraphStage(model, settings)
            if self.gru_kernels:
                self._encoder = weights.history_encoder(model)
                self._decoder = weights.decoder(model)
            self._sparse_first = None
            if self.folded_map:
                self._map = weights.fold_batch_norm(weights.stage(model, "map_encoder"))
                self._map_out = weights.stage(model, "map_encoder.fc.out")
                weight, bias, stride = self._map[0][0]
                if settings.lit_first_conv and map_kernels.supports(tuple(weight.shape),
                                                                    tuple(stride)):
                    self._sparse_first = (map_kernels.arrange_weight(weight.numpy(), stride[0]),
                                          tensor_kernel_array(bias), stride[0])

    def describe(self) -> str:
        """One line for logs: which paths this model takes."""
        gru = gru_kernels.describe() if self.gru_kernels else "GRU loops: torch's nn modules"
        cnn = "torch's nn modules"
        if self.folded_map:
            cnn = "BatchNorm folded, first convolution " + (
                f"over lit pixels (Numba; the node crops them as lit-pixel lists) while at "
                f"most {map_kernels.MAX_LIT_FRACTION:.0%} are lit"
                if self._sparse_first is not None else "dense")
        return (f"engine torch: {gru}; map encoder: {cnn}; graph layers: "
                f"{self.graph.describe()}")

    def __call__(self, graph: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, K, Tf, 2) paths in each target's frame and (B, K) logits: ``ReCoG.forward``'s."""
        model = self.model
        clock = [time.perf_counter()]
        with torch.inference_mode():
            features = (self._encode_histories(graph.histories) if self.gru_kernels
                        else model.encode_histories(graph.histories))
            clock.append(time.perf_counter())
            map_features = None
            if self.config.variant == "GH":
                map_features = (self._encode_map(graph.patches) if self.folded_map
                                else model.map_encoder(graph.patches))
            clock.append(time.perf_counter())
            decoder_input = self.graph(graph, features, map_features)
            clock.append(time.perf_counter())
            decoded = (self._decode(decoder_input) if self.gru_kernels
                       else model.decode(decoder_input))
            paths, logits = model.outputs(graph, decoder_input, decoded)
        clock.append(time.perf_counter())
        self._local.ms = dict(zip(STAGES, (1e3 * (b - a) for a, b in zip(clock, clock[1:]))))
        return paths, logits

    def stage_ms(self) -> dict[str, float]:
        """Milliseconds of each of ``STAGES`` in the calling thread's last call."""
        return dict(getattr(self._local, "ms", {}))

    @property
    def reads_star_graph(self) -> bool:
        """Whether ``graph`` may be a ``graph.StarGraph`` (``GraphStage.reads_star_graph``)."""
        return self.graph.reads_star_graph

    # ------------------------------------------------------------------ history encoder
    def _encode_histories(self, histories: torch.Tensor) -> torch.Tensor:
        """
        Run the 1-layer GRU encoder with compiled steps.

        Emb and every step's input projection are one matrix product each over (Th V) rows (Emb's
        activation in place); the projection's bias is added in the gate pass (see
        ``gru_last_state``); the Th-step loop runs compiled and keeps only the last state
        (nn.GRU also stores every step's output).
        """
        v, th, _ = histories.shape
        w = self._encoder
        embedded = F.leaky_relu_(torch.addmm(w["embed_b"], histories.transpose(0, 1).reshape(
            th * v, -1), w["embed_w"]), LEAKY_SLOPE)
        steps = torch.mm(embedded, w["w_ih"]).view(th, v, -1)
        last = gru_kernels.gru_last_state(steps.numpy(), w["bias"], w["w_hh"], w["b_hn"])
        return self.model.history_features(torch.from_numpy(last))

    # ------------------------------------------------------------------ map encoder
    @property
    def reads_listed_patches(self) -> bool:
        """Whether ``graph.patches`` may be ``LitPatches`` (the first convolution over them)."""
        return self.folded_map and self._sparse_first is not None

    def _encode_map(self, patches: torch.Tensor | LitPatches) -> torch.Tensor:
        convs, (fc_weight, fc_bias) = self._map
        first = None
        if isinstance(patches, LitPatches):  # given only where reads_listed_patches
            taps, bias, stride = self._sparse_first
            first = map_kernels.first_conv_leaky_listed(patches, taps, bias, stride, LEAKY_SLOPE)
        elif self._sparse_first is not None:
            taps, bias, stride = self._sparse_first
            first = map_kernels.first_conv_leaky(patches.numpy(), taps, bias, stride, LEAKY_SLOPE)
        if first is None:
            x = patches.unsqueeze(1)
        else:
            x = torch.from_numpy(first).permute(0, 3, 1, 2)
            convs = convs[1:]
        for weight, bias, stride in convs:
            x = F.leaky_relu_(F.conv2d(x, weight, bias, stride), LEAKY_SLOPE)
        x = F.leaky_relu_(F.linear(x.flatten(1), fc_weight, fc_bias), LEAKY_SLOPE)
        return F.leaky_relu(self._map_out(x), LEAKY_SLOPE)

    # ------------------------------------------------------------------ decoder
    def _decode(self, x: torch.Tensor) -> torch.Tensor:
        """
        Run the 2-layer GRU decoder with compiled steps.

        Its input is the same at every step, so layer 1's input projection is computed once;
        layer 1's recurrent product and layer 2's input product (both of layer 1's new state)
        are one matrix product. All modes' rows are one batch.
        """
        w = self._decoder
        gi0 = torch.addmm(w["bias0"], self.model.decoder_rows(x), w["w_ih0"])
        states = gru_kernels.gru2_constant_input(gi0.numpy(), w["w_shared"], w["bias1"],
                                                 w["w_hh1"], w["b_hn0"], w["b_hn1"],
                                                 self.config.tf)
        return self.model.positions(torch.from_numpy(states).transpose(0, 1))


class ReferenceModel:
    """
    The network's own modules under ``inference_mode``.

    What :class:`PreparedModel` is checked and timed against (``--compare-reference``).
    """

    engine = "reference"
    reads_star_graph = False
    reads_listed_patches = False

    def __init__(self, model: ReCoG):
        self.model = model.eval()
        self.config = model.config

    def describe(self) -> str:
        return "engine reference: torch's nn modules"

    def __call__(self, graph: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.inference_mode():
            return self.model(graph)
