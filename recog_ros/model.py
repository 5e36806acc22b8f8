"""ReCoG (Mo, Xing, Lv): RNN + CNN encoders, a two-layer GNN over a heterogeneous graph, RNN decoder.

Variants (the paper's ablation): ``R`` (target RNN only), ``GR`` (vehicle-only graph), ``GH``
(vehicles + one map node = ReCoG). Encoders are swappable: RNN ``gru``/``lstm``, GNN ``gat``/``gcn``,
inputs ``d2`` (x, y), ``d4`` (+ vx, vy), ``d5`` (+ psi).

Graph of one sample, nodes in the order [target v1, neighbours..., map node]; edges
E = {v1 -> v_j, j = 1..N-1} U {v_j -> v1, j = 1..N} (DESIGN.md section 2). All graphs of a batch
form one PyG ``Batch`` and go through one forward pass.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F
from torch_geometric.data import Batch

from . import cpu_kernels

INPUT_DIMS = {"d2": 2, "d4": 4, "d5": 5}
# fixed unit scales: inputs enter in tens of metres (and m/s), outputs leave in metres; this keeps
# the linear layers near unit gain so Adam at 1e-3 converges within the paper's 10 epochs
INPUT_SCALE = 0.1
OUTPUT_SCALE = 10.0
VARIANTS = ("R", "GR", "GH")


@dataclass(frozen=True)
class ModelConfig:
    variant: str = "GH"
    rnn: str = "gru"
    gnn: str = "gat"
    inputs: str = "d4"
    th: int = 30
    tf: int = 50
    embed: int = 64
    enc_hidden: int = 64
    dec_hidden: int = 128
    feature: int = 64
    gat_heads: int = 1

    def __post_init__(self):
        checks = {"variant": (self.variant, VARIANTS), "rnn": (self.rnn, ("gru", "lstm")),
                  "gnn": (self.gnn, ("gat", "gcn")), "inputs": (self.inputs, tuple(INPUT_DIMS))}
        for name, (value, allowed) in checks.items():
            if value not in allowed:
                raise ValueError(f"model config: {name} must be one of {allowed}, got {value!r}")
        if self.th < 1 or self.tf < 1:
            raise ValueError(f"model config: th and tf must be positive, got th={self.th} tf={self.tf}")

    def to_dict(self) -> dict:
        return asdict(self)


def _rnn(kind: str, size_in: int, hidden: int, layers: int) -> nn.Module:
    cls = nn.GRU if kind == "gru" else nn.LSTM
    return cls(size_in, hidden, num_layers=layers, batch_first=True)


LEAKY_SLOPE = 0.1  # every LeakyReLU of the model (the inference paths call F.leaky_relu_ with it)


def _act() -> nn.Module:
    return nn.LeakyReLU(LEAKY_SLOPE)


class MapEncoder(nn.Module):
    """[Conv(8,k16,s4), LeakyReLU, BN], [Conv(16,k8,s4), ...], [Conv(32,k4,s2), ...], FC, FC."""

    fast_inference = True  # fold BatchNorm at inference (ReCoG.set_fast_inference)

    def __init__(self, feature: int):
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(1, 8, 16, 4), _act(), nn.BatchNorm2d(8),
            nn.Conv2d(8, 16, 8, 4), _act(), nn.BatchNorm2d(16),
            nn.Conv2d(16, 32, 4, 2), _act(), nn.BatchNorm2d(32))
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(32 * 3 * 3, 128), _act(),
                                nn.Linear(128, feature), _act())

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        if not _use_inference_path(self):
            return self.fc(self.conv(patches.unsqueeze(1)))
        return self._forward_folded(patches.unsqueeze(1))

    def _forward_folded(self, x: torch.Tensor) -> torch.Tensor:
        """Inference with each (eval-mode) BatchNorm folded into the next layer (_fold_batch_norm):
        saves a full pass over every feature map."""
        convs, (fc_weight, fc_bias) = inference_weights(self, self._fold_batch_norm)
        for weight, bias, stride in convs:
            x = F.leaky_relu_(F.conv2d(x, weight, bias, stride), LEAKY_SLOPE)
        x = F.leaky_relu_(F.linear(x.flatten(1), fc_weight, fc_bias), LEAKY_SLOPE)
        return self.fc[4](self.fc[3](x))

    def _fold_batch_norm(self):
        """(weight, bias, stride) of the three convolutions and (weight, bias) of the first linear
        layer with the BatchNorm before each folded in: BN(y) = a y + c per channel, so
        W (a y + c) + b = (W a) y + (W c + b); the convolutions have no padding, so this is exact
        up to rounding."""
        conv = self.conv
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
        fc = self.fc[1]
        area = fc.in_features // conv[6].out_channels       # the last map's pixels; Flatten is channel-major
        a, c = a.repeat_interleave(area), c.repeat_interleave(area)
        return convs, (fc.weight * a, fc.bias + fc.weight @ c)


class ReCoG(nn.Module):
    fast_inference = True  # compiled GRU loops without autograd (set_fast_inference)

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        c = config
        self.embed = nn.Linear(INPUT_DIMS[c.inputs], c.embed)
        self.encoder = _rnn(c.rnn, c.embed, c.enc_hidden, 1)
        self.fc1 = nn.Linear(c.enc_hidden, c.feature)
        if c.variant == "GH":
            self.map_encoder = MapEncoder(c.feature)
        if c.variant in ("GR", "GH"):
            from torch_geometric.nn import GATConv, GCNConv
            node_in = c.feature + 2  # + one-hot type: vehicle [0, 1], map [1, 0]
            if c.gnn == "gat":
                self.gnn1 = GATConv(node_in, c.feature, heads=c.gat_heads, concat=False, add_self_loops=False)
                self.gnn2 = GATConv(c.feature, c.feature, heads=c.gat_heads, concat=False, add_self_loops=False)
            else:
                self.gnn1 = GCNConv(node_in, c.feature, add_self_loops=False)
                self.gnn2 = GCNConv(c.feature, c.feature, add_self_loops=False)
            self.fc3 = nn.Linear(c.feature, c.feature)
            decoder_in = 2 * c.feature
        else:
            decoder_in = c.feature
        self.decoder = _rnn(c.rnn, decoder_in, c.dec_hidden, 2)
        self.fc4 = nn.Linear(c.dec_hidden, 2)
        self.act = _act()

    def set_fast_inference(self, enabled: bool) -> ReCoG:
        """Use (True, the default) or bypass the inference-only code paths: the compiled GRU
        loops (cpu_kernels) and the folded BatchNorm. Bypassed, inference runs the plain nn.GRU /
        nn.BatchNorm2d modules (the reference that `recog bench --compare-reference` times against)."""
        for module in self.modules():
            if isinstance(module, (ReCoG, MapEncoder)):
                module.fast_inference = enabled
        return self

    def encode_histories(self, histories: torch.Tensor) -> torch.Tensor:
        """(V, Th, F) -> (V, feature): Emb -> RNN_enc -> FC1."""
        if self._use_gru_kernels(histories):
            return self.act(self.fc1(self._encode_last_state(histories)))
        _, state = self.encoder(self.act(self.embed(histories * INPUT_SCALE)))
        last = state[0] if isinstance(state, tuple) else state
        return self.act(self.fc1(last[-1]))

    def _use_gru_kernels(self, tensor: torch.Tensor) -> bool:
        """The compiled GRU loops serve CPU float32 inference when Numba is installed; CUDA,
        training, LSTM models and the reference run nn.GRU / nn.LSTM."""
        return (self.config.rnn == "gru" and cpu_kernels.AVAILABLE and tensor.device.type == "cpu"
                and tensor.dtype == torch.float32 and _use_inference_path(self))

    def _encode_last_state(self, histories: torch.Tensor) -> torch.Tensor:
        """The 1-layer GRU encoder for inference: every step's input projection is one matrix
        product over (Th V) rows, then the Th-step loop runs compiled (cpu_kernels) and keeps only
        the last state (nn.GRU also stores every step's output)."""
        v, th, _ = histories.shape
        embedded = F.leaky_relu_(self.embed(histories.transpose(0, 1).reshape(th * v, -1) * INPUT_SCALE),
                                 LEAKY_SLOPE)
        w = inference_weights(self.encoder, self._encoder_weights)
        steps = torch.addmm(w["bias"], embedded, w["w_ih"]).view(th, v, -1)
        return torch.from_numpy(cpu_kernels.gru_last_state(steps.numpy(), w["w_hh"], w["b_hn"]))

    def _encoder_weights(self) -> dict:
        e = self.encoder
        bias, b_hn = fold_hidden_bias(e.bias_ih_l0, e.bias_hh_l0)
        return {"bias": bias, "w_ih": e.weight_ih_l0.t(), "w_hh": _c32(e.weight_hh_l0.t()), "b_hn": _c32(b_hn)}

    def forward(self, graph: Batch) -> torch.Tensor:
        """Predicted future positions of every target, (B, Tf, 2) in each target's local frame."""
        vehicle_features = self.encode_histories(graph.histories)
        target_features = vehicle_features[graph.target_vehicle]
        if self.config.variant == "R":
            decoder_input = target_features
        else:
            x = graph.x_template.clone()
            x[graph.vehicle_node, :-2] = vehicle_features
            if self.config.variant == "GH":
                x[graph.map_node, :-2] = self.map_encoder(graph.patches)
            h = self.act(self.gnn1(x, graph.edge_index))
            h = self.act(self.gnn2(h, graph.edge_index))
            g = self.act(self.fc3(h[graph.target_node]))
            decoder_input = torch.cat([g, target_features], dim=1)
        if self._use_gru_kernels(decoder_input):
            out = self._decode_constant_input(decoder_input)
        else:
            out, _ = self.decoder(decoder_input.unsqueeze(1).expand(-1, self.config.tf, -1))
        return self.fc4(out) * OUTPUT_SCALE

    def _decode_constant_input(self, x: torch.Tensor) -> torch.Tensor:
        """The 2-layer GRU decoder for inference. Its input is the same at every step, so the
        first layer's input projection is computed once instead of Tf times; layer 1's recurrent
        product and layer 2's input product (both of layer 1's new state) are one matrix product;
        the Tf-step loop runs compiled (cpu_kernels). Same numbers as nn.GRU up to float rounding
        (the tests compare them)."""
        w = inference_weights(self.decoder, self._decoder_weights)
        gi0 = torch.addmm(w["bias0"], x, w["w_ih0"])
        states = cpu_kernels.gru2_constant_input(gi0.numpy(), w["w_shared"], w["bias1"], w["w_hh1"], w["b_hn0"],
                                                 w["b_hn1"], self.config.tf)
        return torch.from_numpy(states).transpose(0, 1)

    def _decoder_weights(self) -> dict:
        d = self.decoder
        bias0, b_hn0 = fold_hidden_bias(d.bias_ih_l0, d.bias_hh_l0)
        bias1, b_hn1 = fold_hidden_bias(d.bias_ih_l1, d.bias_hh_l1)
        return {"bias0": bias0, "w_ih0": d.weight_ih_l0.t(), "b_hn0": _c32(b_hn0), "b_hn1": _c32(b_hn1),
                "bias1": _c32(bias1), "w_hh1": _c32(d.weight_hh_l1.t()),
                "w_shared": _c32(torch.cat([d.weight_hh_l0, d.weight_ih_l1]).t())}


def inference_weights(module: nn.Module, build):
    """``build()``'s weight layouts (transposed, folded, contiguous) for the inference paths,
    kept on the module until any of its parameters or buffers is replaced or changed in place
    (an optimizer step, ``load_state_dict``, ``copy_``: each bumps the tensor's version counter).

    The tensors are looked up by name on every call and compared by identity, storage and version
    (10-35 us per module, about half of walking the tree with ``module.parameters()``). The cache
    holds the tensors it was built from, so a replaced one cannot come back at its address.
    """
    cached = module.__dict__.get("_inference_weights")
    if cached is not None:
        names, tensors, versions, value = cached
        current = [getattr(owner, name) for owner, name in names]
        if all(a is b for a, b in zip(current, tensors)) and _versions(current) == versions:
            return value
    names = [(owner, name) for owner in module.modules() for name in (*owner._parameters, *owner._buffers)]
    tensors = [getattr(owner, name) for owner, name in names]
    with torch.no_grad():
        value = build()
    module.__dict__["_inference_weights"] = (names, tensors, _versions(tensors), value)
    return value


def _versions(tensors) -> tuple:
    return tuple((0, 0) if t is None else (t.data_ptr(), t._version) for t in tensors)


def _c32(tensor: torch.Tensor) -> np.ndarray:
    """The layout the compiled kernels take (cpu_kernels.as_kernel_array), detached from the parameter."""
    return cpu_kernels.as_kernel_array(tensor.detach().numpy())


def fold_hidden_bias(b_ih: torch.Tensor, b_hh: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """nn.GRU's biases as cpu_kernels takes them: (b_ih + b_hh[r, z], 3H) for the input side and
    b_hh[n] (H), which stays inside r * (W_hn h + b_hn)."""
    hidden = b_hh.shape[0] // 3
    return b_ih + F.pad(b_hh[:2 * hidden], (0, hidden)), b_hh[2 * hidden:]


def _use_inference_path(module: nn.Module) -> bool:
    """The inference-only code runs for eval-mode modules without autograd, unless switched off
    (ReCoG.set_fast_inference); training and the reference always use the plain modules."""
    return module.fast_inference and not module.training and not torch.is_grad_enabled()


def build_graph_batch(config: ModelConfig, target_hist: np.ndarray, neighbour_hist: np.ndarray,
                      neighbour_counts: np.ndarray, patches: np.ndarray | None,
                      device: str | torch.device = "cpu") -> Batch:
    """One PyG Batch of B graphs, built with array arithmetic (no per-graph Python objects).

    target_hist (B, Th, 5), neighbour_hist (sum(counts), Th, 5) grouped by sample in order,
    patches (B, 160, 160) for GH.
    """
    dims = INPUT_DIMS[config.inputs]
    b = target_hist.shape[0]
    counts = np.asarray(neighbour_counts, np.int64) if config.variant != "R" else np.zeros(b, np.int64)
    has_map = config.variant == "GH"
    vehicles_per_graph = 1 + counts
    nodes_per_graph = vehicles_per_graph + int(has_map)
    node_start = np.concatenate([[0], np.cumsum(nodes_per_graph)[:-1]])
    vehicle_start = np.concatenate([[0], np.cumsum(vehicles_per_graph)[:-1]])
    # vehicle rows: [target_0, nbrs_0..., target_1, nbrs_1...]
    histories = np.zeros((int(vehicles_per_graph.sum()), config.th, dims), np.float32)
    histories[vehicle_start] = target_hist[:, -config.th:, :dims]
    if counts.sum():
        nbr_rows = np.repeat(vehicle_start + 1 - np.cumsum(counts) + counts, counts) + np.arange(counts.sum())
        histories[nbr_rows] = neighbour_hist[:, -config.th:, :dims]
    batch = Batch()
    batch.histories = torch.from_numpy(histories).to(device)
    batch.target_vehicle = torch.from_numpy(vehicle_start).to(device)
    batch.num_graphs_ = b
    if config.variant == "R":
        return batch
    graph_of_vehicle = np.repeat(np.arange(b), vehicles_per_graph)
    rank_in_graph = np.arange(histories.shape[0]) - vehicle_start[graph_of_vehicle]
    vehicle_node = node_start[graph_of_vehicle] + rank_in_graph
    total_nodes = int(nodes_per_graph.sum())
    x = np.zeros((total_nodes, config.feature + 2), np.float32)
    x[vehicle_node, -1] = 1.0                       # vehicle one-hot [0, 1]
    map_node = node_start + vehicles_per_graph      # last node of each graph
    if has_map:
        x[map_node, -2] = 1.0                       # map one-hot [1, 0]
    target_node = node_start
    # edges: target -> every vehicle (self included), every node (map included) -> target
    target_of_vehicle = target_node[graph_of_vehicle]
    out_src, out_dst = target_of_vehicle, vehicle_node
    others = vehicle_node[rank_in_graph > 0]
    in_src = [others]
    in_dst = [target_of_vehicle[rank_in_graph > 0]]
    if has_map:
        in_src.append(map_node)
        in_dst.append(target_node)
    edge_index = np.stack([np.concatenate([out_src, *in_src]), np.concatenate([out_dst, *in_dst])])
    batch.x_template = torch.from_numpy(x).to(device)
    batch.edge_index = torch.from_numpy(edge_index.astype(np.int64)).to(device)
    batch.vehicle_node = torch.from_numpy(vehicle_node).to(device)
    batch.target_node = torch.from_numpy(target_node).to(device)
    batch.batch = torch.from_numpy(np.repeat(np.arange(b), nodes_per_graph)).to(device)
    if has_map:
        batch.map_node = torch.from_numpy(map_node).to(device)
        batch.patches = torch.from_numpy(np.ascontiguousarray(patches, np.float32)).to(device)
    return batch


def ade_loss(prediction: torch.Tensor, future: torch.Tensor) -> torch.Tensor:
    """Mean over samples and steps of the Euclidean displacement (the paper's ADE)."""
    return torch.linalg.vector_norm(prediction - future, dim=-1).mean()
