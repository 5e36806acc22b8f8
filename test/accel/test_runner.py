"""The prepared model and its kernels against the network's own modules."""
from __future__ import annotations

import numpy as np
import pytest
from recog_ros.accel import weights
from recog_ros.accel.graph_kernels import graph_part
from recog_ros.accel.runner import compiled_graph_applies, PreparedModel
from recog_ros.accel.settings import KernelSettings
from recog_ros.model.graph import build_graph_batch, interleave_vehicle_rows, star_graph
from recog_ros.model.network import ModelConfig, ReCoG
from scenes import random_graph_batch
import torch


def _model_with_batch_statistics(config: ModelConfig) -> ReCoG:
    """Make a model whose BatchNorm layers have non-trivial running statistics and weights."""
    model = ReCoG(config).eval()
    generator = torch.Generator().manual_seed(0)
    for bn in (m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)):
        size = bn.num_features
        bn.running_mean.copy_(torch.randn(size, generator=generator))
        bn.running_var.copy_(torch.rand(size, generator=generator) + 0.5)
        with torch.no_grad():
            bn.weight.copy_(torch.randn(size, generator=generator))
            bn.bias.copy_(torch.randn(size, generator=generator))
    return model


@pytest.mark.parametrize("lit", [0.02, 0.3])  # the lit-pixel first convolution, the dense one
def test_inference_paths_equal_the_training_modules(rng, lit):
    """
    The prepared inference model gives the numbers of nn.GRU and nn.BatchNorm2d.

    Its compiled encoder and decoder loops and its BatchNorm folded into the next layer are
    checked with non-trivial running statistics.
    """
    config = ModelConfig(variant="GH", th=5, tf=12)
    model = _model_with_batch_statistics(config)
    generator = torch.Generator().manual_seed(0)
    graph = random_graph_batch(config, rng)
    graph.patches = (torch.rand(graph.patches.shape, generator=generator) < lit).float()
    prepared = PreparedModel(model)
    assert prepared.gru_kernels and prepared.folded_map and prepared.graph.compiled
    fast = prepared(graph)
    with torch.no_grad():
        reference = model(graph)                 # nn.GRU and nn.BatchNorm2d modules
    torch.testing.assert_close(fast, reference, rtol=1e-5, atol=1e-5)
    # weights changed later (in place, or a parameter replaced) are followed by a new preparation
    with torch.no_grad():
        model.decoder.weight_hh_l1.mul_(1.5)
        model.encoder.bias_hh_l0.add_(0.3)
        model.map_encoder.conv.bn2.running_var.mul_(2.0)
        conv = model.map_encoder.conv.conv2
        conv.weight = torch.nn.Parameter(conv.weight * 3.0)
        changed_reference = model(graph)
    changed = PreparedModel(model)(graph)
    assert (changed[0] - fast[0]).abs().max() > 1e-3  # far beyond the 1e-5 the paths agree to
    torch.testing.assert_close(changed, changed_reference, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("decoder", ["heads", "embedding"])
@pytest.mark.parametrize("engine", ["torch", "onnxruntime"])
def test_k_modes_run_as_one_batch_with_the_training_modules_numbers(rng, decoder, engine):
    """A K-mode model's decoder rows go through the compiled (or exported) decoder at once."""
    from recog_ros.accel.engines import CLOSENESS_M, EngineUnavailable, make_runner
    config = ModelConfig(variant="GH", th=5, tf=12, modes=4, mode_decoder=decoder)
    model = _model_with_batch_statistics(config)
    graph = random_graph_batch(config, rng)
    graph.patches = (graph.patches < 0.02).float()
    try:
        runner = make_runner(model, engine)
    except EngineUnavailable as error:
        pytest.skip(str(error))
    paths, logits = runner(graph)
    with torch.no_grad():
        reference = model(graph)
    assert paths.shape == (3, 4, 12, 2) and logits.shape == (3, 4)
    # the torch engine to rounding; an exported one to the engines' bound (test_engines.py)
    tolerance = 1e-4 if engine == "torch" else CLOSENESS_M
    torch.testing.assert_close((paths, logits), reference, rtol=0, atol=tolerance)


@pytest.mark.parametrize("kernels", [KernelSettings(lit_first_conv=False),
                                     KernelSettings(compiled_graph=False),
                                     KernelSettings(compiled_gru=False)],
                         ids=["dense_first_conv", "pyg_graph", "nn_gru"])
def test_each_kernel_switched_off_gives_the_same_paths(rng, kernels):
    """Every switch of KernelSettings falls back to the network's own stage, same numbers."""
    config = ModelConfig(variant="GH", th=5, tf=12)
    model = _model_with_batch_statistics(config)
    graph = random_graph_batch(config, rng)
    graph.patches = (graph.patches < 0.02).float()
    switched = PreparedModel(model, kernels)
    assert switched.reads_listed_patches == kernels.lit_first_conv
    assert switched.graph.compiled == kernels.compiled_graph
    assert switched.gru_kernels == kernels.compiled_gru
    torch.testing.assert_close(switched(graph), PreparedModel(model)(graph), rtol=1e-5,
                               atol=1e-5)
    assert "kernels off: " in kernels.describe()


def test_kernel_settings_parse_names_and_refuse_others():
    assert KernelSettings.parse("lit_first_conv=off, compiled_graph=on") == KernelSettings(
        lit_first_conv=False)
    assert KernelSettings.parse("") == KernelSettings()
    for bad in ("lit_first_conv", "fast=on", "compiled_gru=maybe"):
        with pytest.raises(ValueError, match="expected NAME=on|off"):
            KernelSettings.parse(bad)


@pytest.mark.parametrize("variant", ["GR", "GH"])
def test_the_compiled_graph_part_equals_the_two_gat_layers(rng, variant):
    """The graph kernel gives PyG's GATConv numbers (then FC3) on ReCoG's star graphs."""
    config = ModelConfig(variant=variant, th=4, tf=3)
    model = ReCoG(config).eval()
    generator = torch.Generator().manual_seed(1)
    with torch.no_grad():  # sharp attention, biases away from zero: every term shows
        for conv in (model.gnn1, model.gnn2):
            conv.att_src.copy_(torch.randn(conv.att_src.shape, generator=generator) * 3)
            conv.att_dst.copy_(torch.randn(conv.att_dst.shape, generator=generator) * 3)
            conv.bias.copy_(torch.randn(conv.bias.shape, generator=generator))
    counts = (0, 1, 5, 0, 12, 2)
    graph = random_graph_batch(config, rng, counts)
    features = torch.randn(graph.histories.shape[0], config.feature, generator=generator)
    map_features = (torch.randn(len(counts), config.feature, generator=generator)
                    if variant == "GH" else None)
    compiled = graph_part(weights.graph_part(model, 0.1), features.numpy(),
                          None if map_features is None else map_features.numpy(),
                          graph.target_vehicle.numpy(), graph.neighbour_counts.numpy())
    with torch.no_grad():
        torch.testing.assert_close(torch.from_numpy(compiled),
                                   model.interact(graph, features, map_features),
                                   rtol=1e-5, atol=1e-5)
    assert compiled_graph_applies(model)
    assert not compiled_graph_applies(ReCoG(ModelConfig(variant=variant, gnn="gcn")))
    assert not compiled_graph_applies(ReCoG(ModelConfig(variant=variant, gat_heads=2)))


@pytest.mark.parametrize("variant", ["R", "GR", "GH"])
def test_the_star_graph_gives_the_batch_s_paths(rng, variant):
    """Where the graph part runs compiled, the node's lean StarGraph gives the same paths."""
    config = ModelConfig(variant=variant, th=4, tf=3)
    runner = PreparedModel(ReCoG(config).eval())
    assert runner.reads_star_graph
    counts = np.array([0, 1, 5, 0, 12, 2]) if variant != "R" else np.zeros(6, np.int64)
    target = rng.normal(size=(len(counts), config.th, 5)).astype(np.float32)
    neighbours = rng.normal(size=(counts.sum(), config.th, 5)).astype(np.float32)
    patches = (rng.uniform(size=(len(counts), 160, 160)) < 0.03).astype(np.float32)
    patches = patches if variant == "GH" else None
    batch = build_graph_batch(config, target, neighbours, counts, patches)
    rows = interleave_vehicle_rows(target, neighbours, counts, 4)
    torch.testing.assert_close(runner(star_graph(config, rows, counts, patches)), runner(batch),
                               rtol=0, atol=0)


@pytest.mark.parametrize("stage, rename", [("fc3", "fc3_renamed"), ("gnn2", "gat2"),
                                           ("decoder", "rnn_dec"), ("embed", "emb")])
def test_a_renamed_stage_fails_loudly_naming_it(stage, rename):
    """The kernels read weights by name: renaming a stage is an error that names it."""
    model = ReCoG(ModelConfig(variant="GH", th=4, tf=3)).eval()
    model.add_module(rename, getattr(model, stage))
    delattr(model, stage)
    with pytest.raises(weights.StageMissing, match=f"no stage '{stage}'"):
        PreparedModel(model)


def test_a_renamed_map_layer_fails_loudly_naming_it():
    model = ReCoG(ModelConfig(variant="GH", th=4, tf=3)).eval()
    conv = model.map_encoder.conv
    conv.add_module("bn2_renamed", conv.bn2)
    delattr(conv, "bn2")
    with pytest.raises(weights.StageMissing, match="no stage 'conv.bn2'"):
        PreparedModel(model)
