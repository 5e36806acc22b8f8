"""
A loaded ReCoG prepared once for inference: the same stages, faster kernels where they apply.

Training and evaluation code calls the network (``ReCoG.forward``); the node, ``recog eval`` and
the bench call :class:`InferenceModel`, which runs the network's own stages and swaps four of
them on the CPU:

- the history encoder's and the decoder's GRU step loops run compiled (``gru_kernels``); the
  decoder's input is the same at every step, so layer 1's input product is computed once;
- the two GAT layers run as the attention of ReCoG's star graph (``star_attention``): a dozen
  dense tensor operations instead of PyG's message passing; with Numba, that and FC3 are one
  compiled call that releases the GIL (``star_kernels``);
- each eval-mode BatchNorm of the map encoder is folded into the next layer's weights, and its
  first convolution runs over the patches' lit pixels only while few are lit (``map_kernels``);
  ``graph.patches`` may then be ``LitPatches``, the lit-pixel lists the node crops straight
  from the raster (``data.lit_crops``), which never become dense arrays.

The weight layouts these need (transposed, bias-folded, BatchNorm-folded) are built once, when
the model is prepared, not on every call: prepare again after changing weights (the node and
``recog eval`` load a checkpoint and never change it).
On CUDA, with LSTM models, or without Numba the network's own modules run (the star attention
needs neither Numba nor a GRU: one-head GAT models on the CPU take it).
"""
from __future__ import annotations

import os

import torch
from torch.nn import functional as F
from torch_geometric.data import Batch

from . import gru_kernels, map_kernels, star_kernels
from .network import INPUT_SCALE, LEAKY_SLOPE, MapEncoder, ReCoG
from ..common.lit_patches import LitPatches


def fold_hidden_bias(b_ih: torch.Tensor, b_hh: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """
    Return nn.GRU's biases as gru_kernels takes them.

    (b_ih + b_hh[r, z], 3H) for the input side and b_hh[n] (H), which stays inside
    r * (W_hn h + b_hn).
    """
    hidden = b_hh.shape[0] // 3
    return b_ih + F.pad(b_hh[:2 * hidden], (0, hidden)), b_hh[2 * hidden:]


def fold_batch_norm(encoder: MapEncoder):
    """
    Fold each eval-mode BatchNorm of the map encoder into the layer after it.

    BN(y) = a y + c per channel, so W (a y + c) + b = (W a) y + (W c + b); the convolutions have
    no padding, so this is exact up to rounding. Returns (weight, bias, stride) of the three
    convolutions and (weight, bias) of the first linear layer.
    """
    conv = encoder.conv
    a, c = None, None
    convs = []
    for k in range(0, 9, 3):
        layer, bn = conv[k], conv[k + 2]
        weight, bias = layer.weight, layer.bias
        if a is not None:
            bias = bias + (weight * c[None, :, None, None]).sum((1, 2, 3))
            weight = weight * a[None, :, None, None]
        convs.append((weight, bias, layer.stride))
        a = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        c = bn.bias - bn.running_mean * a
    fc = encoder.fc[1]
    # the last map's pixels; Flatten is channel-major
    area = fc.in_features // conv[6].out_channels
    a, c = a.repeat_interleave(area), c.repeat_interleave(area)
    return convs, (fc.weight * a, fc.bias + fc.weight @ c)


_kernel_array = gru_kernels.tensor_kernel_array

#: ``RECOG_ROS_GRAPH_LAYERS=pyg`` keeps PyG's layers (to compare the two in ``recog bench``)
STAR_ATTENTION = os.environ.get("RECOG_ROS_GRAPH_LAYERS", "star") != "pyg"


def star_attention_applies(model: ReCoG) -> bool:
    """Whether ``star_attention`` computes the model's graph part: one-head GAT layers."""
    c = model.config
    return (STAR_ATTENTION and c.variant in ("GR", "GH") and c.gnn == "gat" and c.gat_heads == 1
            and not getattr(model.gnn1, "residual", False)
            and not getattr(model.gnn2, "residual", False))


def star_attention(gnn1, gnn2, graph: Batch, vehicle_features: torch.Tensor,
                   map_features: torch.Tensor | None, slope: float) -> torch.Tensor:
    """
    act(GAT2(act(GAT1(x)))) at each target node of ReCoG's star graphs, (B, feature).

    The same numbers as the two GATConv layers on ``graph.edge_index`` (one head, no self-loops
    added), by the graph's shape (``model.graph``): a target attends over itself, its
    neighbours and its map node; a neighbour's only in-edge comes from its target, so after
    layer 1 it holds its target's transformed features; the map node has no in-edge and holds
    the bias. Layer 2 is needed at the targets only, where every neighbour brings the same
    value: one term weighted by the neighbour count.
    """
    w1, src1, dst1, b1, gat_slope1 = star_kernels.gat_parts(gnn1)
    w2, src2, dst2, b2, gat_slope2 = star_kernels.gat_parts(gnn2)
    feature = vehicle_features.shape[1]
    owner = graph.vehicle_graph
    targets = graph.target_vehicle
    b = targets.shape[0]
    # layer 1; the one-hot type columns [map, vehicle] add a column of the weight
    z_vehicle = torch.addmm(w1[:, feature + 1], vehicle_features, w1[:, :feature].t())
    z_target = z_vehicle[targets]
    score_to_target = z_target @ dst1
    logits = F.leaky_relu(z_vehicle @ src1 + score_to_target[owner], gat_slope1)
    peak = torch.full((b,), -torch.inf).scatter_reduce_(0, owner, logits, "amax")
    if map_features is not None:
        z_map = torch.addmm(w1[:, feature], map_features, w1[:, :feature].t())
        map_logit = F.leaky_relu(z_map @ src1 + score_to_target, gat_slope1)
        peak = torch.maximum(peak, map_logit)
    weight = torch.exp(logits - peak[owner])
    total = torch.zeros(b).index_add_(0, owner, weight)
    summed = torch.zeros(b, feature).index_add_(0, owner, weight[:, None] * z_vehicle)
    if map_features is not None:
        map_weight = torch.exp(map_logit - peak)
        total += map_weight
        summed += map_weight[:, None] * z_map
    h_target = F.leaky_relu(summed / total[:, None] + b1, slope)
    h_neighbour = F.leaky_relu(z_target + b1, slope)
    # layer 2 at the targets: self, the neighbours (one value, counted), the map node (the bias)
    y_target = h_target @ w2.t()
    y_neighbour = h_neighbour @ w2.t()
    score_to_target = y_target @ dst2
    terms = [y_target, y_neighbour]
    logit = [F.leaky_relu(y @ src2 + score_to_target, gat_slope2) for y in terms]
    counts = [torch.ones(b), graph.neighbour_counts.to(y_target.dtype)]
    if map_features is not None:
        y_map = (F.leaky_relu(b1, slope) @ w2.t()).expand(b, -1)
        terms.append(y_map)
        logit.append(F.leaky_relu(y_map @ src2 + score_to_target, gat_slope2))
        counts.append(torch.ones(b))
    logit = torch.stack(logit)
    # a target without neighbours has no neighbour term
    logit = logit.masked_fill(torch.stack(counts) == 0, -torch.inf)
    weight = torch.stack(counts) * torch.exp(logit - logit.amax(0))
    out = (weight[:, :, None] * torch.stack(terms)).sum(0) / weight.sum(0)[:, None] + b2
    return F.leaky_relu(out, slope)


def interact(model: ReCoG, graph: Batch, features: torch.Tensor,
             map_features: torch.Tensor | None) -> torch.Tensor:
    """``ReCoG.interact``, its GAT layers as ``star_attention`` on the CPU where that applies."""
    if not (features.device.type == "cpu" and star_attention_applies(model)):
        return model.interact(graph, features, map_features)
    h = star_attention(model.gnn1, model.gnn2, graph, features, map_features, LEAKY_SLOPE)
    return torch.cat([model.act(model.fc3(h)), features[graph.target_vehicle]], dim=1)


class InferenceModel:
    """``model`` in eval mode with its inference weight layouts built once (see the module)."""

    engine = "torch"

    def __init__(self, model: ReCoG):
        self.model = model.eval()
        self.config = model.config
        device = next(model.parameters()).device
        on_cpu = device.type == "cpu"
        self.gru_kernels = on_cpu and self.config.rnn == "gru" and gru_kernels.AVAILABLE
        self.folded_map = on_cpu and self.config.variant == "GH"
        self.star_attention = on_cpu and star_attention_applies(model)
        with torch.no_grad():
            # the whole graph part as one compiled call (``star_kernels``)
            self._graph_part = (star_kernels.prepare(model, LEAKY_SLOPE)
                                if self.star_attention and star_kernels.AVAILABLE else None)
            if self.gru_kernels:
                self._encoder = self._encoder_weights()
                self._decoder = self._decoder_weights()
            if self.folded_map:
                self._map = fold_batch_norm(model.map_encoder)
                weight, bias, stride = self._map[0][0]
                self._sparse_first = None
                if map_kernels.supports(tuple(weight.shape), tuple(stride)):
                    self._sparse_first = (map_kernels.arrange_weight(weight.numpy(), stride[0]),
                                          _kernel_array(bias), stride[0])

    def describe(self) -> str:
        """One line for logs: which paths this model takes."""
        gru = gru_kernels.describe() if self.gru_kernels else "GRU loops: torch's nn modules"
        cnn = "torch's nn modules"
        if self.folded_map:
            cnn = "BatchNorm folded, first convolution " + (
                f"over lit pixels (Numba; the node crops them as lit-pixel lists) while at "
                f"most {map_kernels.MAX_LIT_FRACTION:.0%} are lit"
                if self._sparse_first is not None else "dense")
        graph = ("star attention" + (", compiled" if self._graph_part is not None else "")
                 if self.star_attention
                 else "torch_geometric" if self.config.variant != "R" else "none")
        return f"engine torch: {gru}; map encoder: {cnn}; graph layers: {graph}"

    def __call__(self, graph: Batch) -> torch.Tensor:
        """(B, Tf, 2) paths in each target's frame, the numbers of ``ReCoG.forward``."""
        model = self.model
        with torch.inference_mode():
            features = (self._encode_histories(graph.histories) if self.gru_kernels
                        else model.encode_histories(graph.histories))
            map_features = None
            if self.config.variant == "GH":
                map_features = (self._encode_map(graph.patches) if self.folded_map
                                else model.map_encoder(graph.patches))
            if self._graph_part is not None:
                decoder_input = torch.from_numpy(star_kernels.graph_part(
                    self._graph_part, features.numpy(),
                    None if map_features is None else map_features.numpy(),
                    graph.target_vehicle.numpy(), graph.neighbour_counts.numpy()))
            else:
                decoder_input = interact(model, graph, features, map_features)
            decoded = (self._decode(decoder_input) if self.gru_kernels
                       else model.decode(decoder_input))
            return model.paths(graph, decoded)

    @property
    def reads_star_graph(self) -> bool:
        """Whether ``graph`` may be a ``graph.StarGraph`` (the graph part runs compiled)."""
        return self._graph_part is not None

    # ------------------------------------------------------------------ history encoder
    def _encoder_weights(self) -> dict:
        e, embed = self.model.encoder, self.model.embed
        bias, b_hn = fold_hidden_bias(e.bias_ih_l0, e.bias_hh_l0)
        # Emb with the input scale folded into its weight
        return {"embed_w": (embed.weight * INPUT_SCALE).t().contiguous(),
                "embed_b": embed.bias.detach().clone(),
                "bias": _kernel_array(bias), "w_ih": e.weight_ih_l0.detach().t().clone(),
                "w_hh": _kernel_array(e.weight_hh_l0.t()), "b_hn": _kernel_array(b_hn)}

    def _encode_histories(self, histories: torch.Tensor) -> torch.Tensor:
        """
        Run the 1-layer GRU encoder with compiled steps.

        Emb and every step's input projection are one matrix product each over (Th V) rows (Emb's
        activation in place: a fresh (Th V, embed) array per call cost more than the product;
        the projection's bias is added in the gate pass, see ``gru_last_state``); the Th-step
        loop runs compiled and keeps only the last state (nn.GRU also stores every step's
        output).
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
        fc = self.model.map_encoder.fc
        return fc[4](fc[3](x))

    # ------------------------------------------------------------------ decoder
    def _decoder_weights(self) -> dict:
        d = self.model.decoder
        bias0, b_hn0 = fold_hidden_bias(d.bias_ih_l0, d.bias_hh_l0)
        bias1, b_hn1 = fold_hidden_bias(d.bias_ih_l1, d.bias_hh_l1)
        return {"bias0": bias0.clone(), "w_ih0": d.weight_ih_l0.detach().t().clone(),
                "b_hn0": _kernel_array(b_hn0), "b_hn1": _kernel_array(b_hn1),
                "bias1": _kernel_array(bias1), "w_hh1": _kernel_array(d.weight_hh_l1.t()),
                "w_shared": _kernel_array(torch.cat([d.weight_hh_l0, d.weight_ih_l1]).t())}

    def _decode(self, x: torch.Tensor) -> torch.Tensor:
        """
        Run the 2-layer GRU decoder with compiled steps.

        Its input is the same at every step, so layer 1's input projection is computed once;
        layer 1's recurrent product and layer 2's input product (both of layer 1's new state)
        are one matrix product.
        """
        w = self._decoder
        gi0 = torch.addmm(w["bias0"], x, w["w_ih0"])
        states = gru_kernels.gru2_constant_input(gi0.numpy(), w["w_shared"], w["bias1"],
                                                 w["w_hh1"], w["b_hn0"], w["b_hn1"],
                                                 self.config.tf)
        return self.model.positions(torch.from_numpy(states).transpose(0, 1))


class ReferenceModel:
    """
    The network's own modules under ``inference_mode``.

    What :class:`InferenceModel` is checked and timed against (``--compare-reference``).
    """

    engine = "reference"

    def __init__(self, model: ReCoG):
        self.model = model.eval()
        self.config = model.config

    def describe(self) -> str:
        return "engine reference: torch's nn modules"

    def __call__(self, graph: Batch) -> torch.Tensor:
        with torch.inference_mode():
            return self.model(graph)
