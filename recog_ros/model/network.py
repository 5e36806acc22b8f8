"""
ReCoG (Mo, Xing, Lv): RNN + CNN encoders, a two-layer GNN over a heterogeneous graph, RNN decoder.

Variants (the paper's ablation): ``R`` (target RNN only), ``GR`` (vehicle-only graph), ``GH``
(vehicles + one map node = ReCoG). Encoders are swappable: RNN ``gru``/``lstm``, GNN
``gat``/``gcn``, inputs ``d2`` (x, y), ``d4`` (+ vx, vy), ``d5`` (+ psi).

The network is written as its four stages (history encoder, map encoder, interaction, decoder);
``forward`` is the composition and nothing else. ``modes`` K > 1 (``model.modes``) makes the
decoder emit K futures per target and a head score them; K = 1 is the paper's network,
parameter for parameter, and the calls into ``model.modes`` are then the identity. The losses
are ``model.loss``.

Every layer has a name (``conv.conv1``, ``fc.hidden``, ``fc3``, ...): the accelerator layer
(``recog_ros.accel``) reads the weights by those names, never by position. Graphs come from
``model.graph``.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch_geometric.data import Batch

from . import modes
from ..common.frames import NEIGHBOUR_RADIUS_M, STEP_S

INPUT_DIMS = {"d2": 2, "d4": 4, "d5": 5}
# fixed unit scales: inputs enter in tens of metres (and m/s), outputs leave in metres; this keeps
# the linear layers near unit gain so Adam at 1e-3 converges within the paper's 10 epochs
INPUT_SCALE = 0.1
OUTPUT_SCALE = 10.0
VARIANTS = ("R", "GR", "GH")
# what FC4's numbers mean: the path itself, or the path's offset from constant velocity (the
# target keeps its last velocity); the offset form predicts standing for a standing vehicle
# whatever the network has seen, which keeps it physical on traffic slower than its training
OUTPUTS = ("positions", "cv_offset")
LEAKY_SLOPE = 0.1  # the paper's only activation: LeakyReLU(0.1)
# a graph node's features end with its type as a one-hot, in this column order
NODE_TYPES = ("map", "vehicle")
MODE_DECODERS = modes.MODE_DECODERS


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
    output: str = "positions"
    # the radius the training graphs were built with: the node builds its graphs with it too
    neighbour_radius_m: float = NEIGHBOUR_RADIUS_M
    # futures per target (K) and how the decoder makes them; K = 1: the single-path network
    modes: int = 1
    mode_decoder: str = "heads"
    # the modes' probabilities are softmax(logits / temperature), fitted on held-out data after
    # training (``learning.calibration``); 1 until fitted
    mode_temperature: float = 1.0

    def __post_init__(self):
        checks = {"variant": (self.variant, VARIANTS), "rnn": (self.rnn, ("gru", "lstm")),
                  "gnn": (self.gnn, ("gat", "gcn")), "inputs": (self.inputs, tuple(INPUT_DIMS)),
                  "output": (self.output, OUTPUTS), "mode_decoder": (self.mode_decoder,
                                                                     MODE_DECODERS)}
        for name, (value, allowed) in checks.items():
            if value not in allowed:
                raise ValueError(f"model config: {name} must be one of {allowed}, got {value!r}")
        if self.th < 1 or self.tf < 1:
            raise ValueError(f"model config: th and tf must be positive, got th={self.th} "
                             f"tf={self.tf}")
        if isinstance(self.modes, bool) or not isinstance(self.modes, int) or self.modes < 1:
            raise ValueError(f"model config: modes must be a whole number of at least 1, got "
                             f"{self.modes!r}")
        if not (isinstance(self.mode_temperature, (int, float))
                and 0.05 <= self.mode_temperature <= 20.0):
            raise ValueError(f"model config: mode_temperature must be within 0.05-20, got "
                             f"{self.mode_temperature!r}")
        if not self.neighbour_radius_m > 0:
            raise ValueError(f"model config: neighbour_radius_m must be positive, got "
                             f"{self.neighbour_radius_m}")

    def to_dict(self) -> dict:
        """Return the config as stored; a single-mode one without the mode fields, as before."""
        stored = asdict(self)
        if self.modes == 1:
            del stored["modes"], stored["mode_decoder"], stored["mode_temperature"]
        return stored


def _rnn(kind: str, size_in: int, hidden: int, layers: int) -> nn.Module:
    cls = nn.GRU if kind == "gru" else nn.LSTM
    return cls(size_in, hidden, num_layers=layers, batch_first=True)


def _act() -> nn.Module:
    return nn.LeakyReLU(LEAKY_SLOPE)


class MapEncoder(nn.Module):
    """[Conv(8,k16,s4), LeakyReLU, BN], [Conv(16,k8,s4), ...], [Conv(32,k4,s2), ...], FC, FC."""

    #: the (convolution, BatchNorm) layers of each block, first to last: conv -> LeakyReLU -> BN
    BLOCKS = (("conv1", "bn1"), ("conv2", "bn2"), ("conv3", "bn3"))

    def __init__(self, feature: int):
        super().__init__()
        self.conv = nn.Sequential(OrderedDict([
            ("conv1", nn.Conv2d(1, 8, 16, 4)), ("act1", _act()), ("bn1", nn.BatchNorm2d(8)),
            ("conv2", nn.Conv2d(8, 16, 8, 4)), ("act2", _act()), ("bn2", nn.BatchNorm2d(16)),
            ("conv3", nn.Conv2d(16, 32, 4, 2)), ("act3", _act()), ("bn3", nn.BatchNorm2d(32))]))
        self.fc = nn.Sequential(OrderedDict([
            ("flatten", nn.Flatten()), ("hidden", nn.Linear(32 * 3 * 3, 128)), ("act1", _act()),
            ("out", nn.Linear(128, feature)), ("act2", _act())]))

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        return self.fc(self.conv(patches.unsqueeze(1)))


class ReCoG(nn.Module):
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
            node_in = c.feature + len(NODE_TYPES)  # + the one-hot type
            if c.gnn == "gat":
                self.gnn1 = GATConv(node_in, c.feature, heads=c.gat_heads, concat=False,
                                    add_self_loops=False)
                self.gnn2 = GATConv(c.feature, c.feature, heads=c.gat_heads, concat=False,
                                    add_self_loops=False)
            else:
                self.gnn1 = GCNConv(node_in, c.feature, add_self_loops=False)
                self.gnn2 = GCNConv(c.feature, c.feature, add_self_loops=False)
            self.fc3 = nn.Linear(c.feature, c.feature)
            decoder_in = 2 * c.feature
        else:
            decoder_in = c.feature
        self.decoder = _rnn(c.rnn, decoder_in, c.dec_hidden, 2)
        self.fc4 = nn.Linear(c.dec_hidden, 2 * modes.paths_per_row(c))
        if c.modes > 1:  # the mode embedding and the modes' scoring head (model.modes)
            modes.add_layers(self, decoder_in, _act)
        self.act = _act()

    def type_column(self, node_type: str) -> int:
        """Return the column of a graph node's features that holds its one-hot ``node_type``."""
        return self.config.feature + NODE_TYPES.index(node_type)

    def embed_inputs(self, states: torch.Tensor) -> torch.Tensor:
        """Emb: (..., F) vehicle states -> (..., embed)."""
        return self.act(self.embed(states * INPUT_SCALE))

    def history_features(self, last_state: torch.Tensor) -> torch.Tensor:
        """FC1 on RNN_enc's last state: (V, enc_hidden) -> (V, feature)."""
        return self.act(self.fc1(last_state))

    def encode_histories(self, histories: torch.Tensor) -> torch.Tensor:
        """(V, Th, F) -> (V, feature): Emb -> RNN_enc -> FC1."""
        _, state = self.encoder(self.embed_inputs(histories))
        last = state[0] if isinstance(state, tuple) else state
        return self.history_features(last[-1])

    def interact(self, graph: Batch, vehicle_features: torch.Tensor,
                 map_features: torch.Tensor | None) -> torch.Tensor:
        """Run the graph part: (B, decoder input) per target, [g || r1] (R: r1 alone)."""
        target_features = vehicle_features[graph.target_vehicle]
        if self.config.variant == "R":
            return target_features
        x = graph.x_template.clone()
        x[graph.vehicle_node, :self.config.feature] = vehicle_features
        if map_features is not None:
            x[graph.map_node, :self.config.feature] = map_features
        h = self.act(self.gnn1(x, graph.edge_index))
        h = self.act(self.gnn2(h, graph.edge_index))
        g = self.act(self.fc3(h[graph.target_node]))
        return torch.cat([g, target_features], dim=1)

    def decoder_rows(self, decoder_input: torch.Tensor) -> torch.Tensor:
        """Make RNN_dec's input rows: one per target (``modes.decoder_rows`` for K > 1)."""
        return modes.decoder_rows(self, decoder_input)

    def decode(self, decoder_input: torch.Tensor) -> torch.Tensor:
        """RNN_dec on the same input at every step, then FC4: (B, D) -> (B, K, Tf, 2)."""
        rows = self.decoder_rows(decoder_input)
        states, _ = self.decoder(rows.unsqueeze(1).expand(-1, self.config.tf, -1))
        return self.positions(states)

    def positions(self, decoder_states: torch.Tensor) -> torch.Tensor:
        """FC4: decoder states -> (B, K, Tf, 2) positions in metres (``modes.arrange``)."""
        return modes.arrange(self.config, self.fc4(decoder_states) * OUTPUT_SCALE)

    def outputs(self, graph: Batch, decoder_input: torch.Tensor,
                decoded: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Make the decoder output paths and score them: ``forward``'s (paths, logits)."""
        paths = self.paths(graph, decoded)
        return paths, modes.logits(self, decoder_input, paths, INPUT_SCALE)

    def paths(self, graph: Batch, decoded: torch.Tensor) -> torch.Tensor:
        """Turn the decoder output (B, K, Tf, 2) into paths: itself, or an offset from CV."""
        if self.config.output == "positions":
            return decoded
        return decoded + constant_velocity(graph.histories[graph.target_vehicle],
                                           self.config.tf).unsqueeze(1)

    def forward(self, graph: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """Every target's K futures, (B, K, Tf, 2) in its local frame, and their (B, K) logits."""
        map_features = self.map_encoder(graph.patches) if self.config.variant == "GH" else None
        decoder_input = self.interact(graph, self.encode_histories(graph.histories), map_features)
        return self.outputs(graph, decoder_input, self.decode(decoder_input))


def constant_velocity(histories: torch.Tensor, tf: int) -> torch.Tensor:
    """(B, Th, F) target histories -> (B, Tf, 2): the last velocity held from the last position."""
    last = histories[:, -1]
    if histories.shape[-1] >= 4:
        velocity = last[:, 2:4]
    else:  # positions only: the last step's displacement
        velocity = (last[:, :2] - histories[:, -2, :2]) / STEP_S if histories.shape[1] > 1 \
            else torch.zeros_like(last[:, :2])
    steps = torch.arange(1, tf + 1, dtype=histories.dtype, device=histories.device) * STEP_S
    return last[:, None, :2] + velocity[:, None, :] * steps[None, :, None]
