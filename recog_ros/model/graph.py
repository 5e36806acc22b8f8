"""
The batched heterogeneous graph of ReCoG, built with array arithmetic.

Graph of one sample, nodes in the order [target v1, neighbours..., map node]; edges
E = {v1 -> v_j, j = 1..N-1} U {v_j -> v1, j = 1..N}. All graphs of a batch
form one PyG ``Batch`` and go through one forward pass; no per-graph Python objects are made.
"""
from __future__ import annotations

import numpy as np
import torch
from torch_geometric.data import Batch

from .network import INPUT_DIMS, ModelConfig, NODE_TYPES
from ..common.lit_patches import LitPatches


def _vehicle_start(counts: np.ndarray) -> np.ndarray:
    """Each graph's first vehicle row (its target's): graphs of 1 + counts rows, in order."""
    return np.concatenate([[0], np.cumsum(1 + counts)[:-1]]).astype(np.int64)


def _patches(patches, device) -> torch.Tensor | LitPatches:
    """Return the patches as the model reads them: a float32 tensor, or ``LitPatches`` as is."""
    if isinstance(patches, LitPatches):
        return patches
    return torch.from_numpy(np.ascontiguousarray(patches, np.float32)).to(device)


def interleave_vehicle_rows(target_hist: np.ndarray, neighbour_hist: np.ndarray,
                            neighbour_counts: np.ndarray, dims: int) -> np.ndarray:
    """
    (B + sum(counts), Th, dims) float32 vehicle rows: [target_0, nbrs_0..., target_1, ...].

    target_hist (B, Th, >= dims), neighbour_hist (sum(counts), Th, >= dims) grouped by target.
    """
    counts = np.asarray(neighbour_counts, np.int64)
    vehicle_start = _vehicle_start(counts)
    histories = np.zeros((len(counts) + int(counts.sum()), target_hist.shape[1], dims),
                         np.float32)
    histories[vehicle_start] = target_hist[..., :dims]
    if counts.sum():
        first_row = vehicle_start + 1 - np.cumsum(counts) + counts
        nbr_rows = np.repeat(first_row, counts) + np.arange(counts.sum())
        histories[nbr_rows] = neighbour_hist[..., :dims]
    return histories


def build_graph_batch(config: ModelConfig, target_hist: np.ndarray, neighbour_hist: np.ndarray,
                      neighbour_counts: np.ndarray, patches: np.ndarray | None,
                      device: str | torch.device = "cpu") -> Batch:
    """
    One PyG Batch of B graphs.

    target_hist (B, Th, 5), neighbour_hist (sum(counts), Th, 5) grouped by sample in order,
    patches (B, PATCH_PX, PATCH_PX) for GH, or their ``LitPatches`` (kept as they are: only
    ``accel.runner.PreparedModel`` on the CPU reads them).
    """
    b = target_hist.shape[0]
    counts = (np.asarray(neighbour_counts, np.int64) if config.variant != "R"
              else np.zeros(b, np.int64))
    histories = interleave_vehicle_rows(target_hist[:, -config.th:],
                                        neighbour_hist[:, -config.th:], counts,
                                        INPUT_DIMS[config.inputs])
    return graph_batch(config, histories, counts, patches, device)


class StarGraph:
    """
    What the prepared model's compiled graph part reads of a batch (``accel.graph_kernels``).

    The vehicle rows, each target's row and neighbour count, the patches: no edges, node
    features or PyG storage, which cost more to build than that part takes to run.
    """

    def __init__(self, histories: torch.Tensor, target_vehicle: torch.Tensor,
                 neighbour_counts: torch.Tensor, patches):
        self.histories = histories
        self.target_vehicle = target_vehicle
        self.neighbour_counts = neighbour_counts
        self.patches = patches


def star_graph(config: ModelConfig, histories: np.ndarray, neighbour_counts: np.ndarray,
               patches: np.ndarray | None, device: str | torch.device = "cpu") -> StarGraph:
    """Build the :class:`StarGraph` of the batch ``graph_batch`` would build from these rows."""
    counts = np.asarray(neighbour_counts, np.int64)
    return StarGraph(torch.from_numpy(histories).to(device),
                     torch.from_numpy(_vehicle_start(counts)).to(device),
                     torch.from_numpy(counts).to(device),
                     None if patches is None else _patches(patches, device))


def graph_batch(config: ModelConfig, histories: np.ndarray, neighbour_counts: np.ndarray,
                patches: np.ndarray | None, device: str | torch.device = "cpu") -> Batch:
    """
    Build the Batch of ``build_graph_batch`` from its vehicle rows, already interleaved.

    histories (B + sum(counts), Th, dims) float32 as ``interleave_vehicle_rows`` lays them out
    (the node's shards make them so, ``predictor.vehicle_rows``); counts all zero for R.
    """
    counts = np.asarray(neighbour_counts, np.int64)
    b = len(counts)
    has_map = config.variant == "GH"
    vehicles_per_graph = 1 + counts
    nodes_per_graph = vehicles_per_graph + int(has_map)
    node_start = np.concatenate([[0], np.cumsum(nodes_per_graph)[:-1]])
    vehicle_start = _vehicle_start(counts)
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
    x = np.zeros((total_nodes, config.feature + len(NODE_TYPES)), np.float32)
    x[vehicle_node, config.feature + NODE_TYPES.index("vehicle")] = 1.0
    map_node = node_start + vehicles_per_graph      # last node of each graph
    if has_map:
        x[map_node, config.feature + NODE_TYPES.index("map")] = 1.0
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
    batch.vehicle_graph = torch.from_numpy(graph_of_vehicle).to(device)
    batch.neighbour_counts = torch.from_numpy(counts).to(device)
    batch.target_node = torch.from_numpy(target_node).to(device)
    batch.batch = torch.from_numpy(np.repeat(np.arange(b), nodes_per_graph)).to(device)
    if has_map:
        batch.map_node = torch.from_numpy(map_node).to(device)
        batch.patches = _patches(patches, device)
    return batch
