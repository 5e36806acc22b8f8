"""Every engine the node can use predicts within CLOSENESS_M of the FP32 reference forward."""
from __future__ import annotations

import numpy as np
import pytest
from recog_ros.accel.engines import (CLOSENESS_M, ENGINES, EngineUnavailable, make_runner,
                                     NODE_ENGINES, runner_with_fallback)
from recog_ros.accel.runner import ReferenceModel
from recog_ros.data.interaction import InteractionRoot, read_lanelet_map
from recog_ros.data.raster import MapRaster
from recog_ros.data.synth import generate_scene
from recog_ros.learning.batches import make_batch
from recog_ros.learning.samples import build_recording_samples, SampleSet
from recog_ros.model.checkpoint import load_checkpoint, PACKAGED, PACKAGED_SINGLE_NO_MAP
import torch

pytestmark = pytest.mark.skipif(not (PACKAGED.is_file() and PACKAGED_SINGLE_NO_MAP.is_file()),
                                reason="packaged models not built yet")


@pytest.fixture(scope="module")
def scene_samples(tmp_path_factory):
    """Build samples of a generated roundabout and intersection (an anchor a second, 1.5 min)."""
    root = tmp_path_factory.mktemp("engines")
    sets = []
    for family in ("roundabout", "intersection"):
        info = generate_scene(family, 31, 1.5, root)
        interaction = InteractionRoot(root)
        (_, tracks), = interaction.load(info["scenario"])
        raster = MapRaster.from_lanelet_map(read_lanelet_map(
            interaction.map_path(info["scenario"])))
        arrays = build_recording_samples(tracks, 30, 50, stride_frames=10)
        sets.append(SampleSet.from_arrays(arrays, [info["scenario"]], [raster]))
    return sets


@pytest.mark.parametrize("engine", [e for e in NODE_ENGINES if e not in ("auto", "reference")])
@pytest.mark.parametrize("checkpoint", [PACKAGED, PACKAGED_SINGLE_NO_MAP], ids=["GH", "GR"])
def test_engine_paths_stay_within_the_bound_of_the_fp32_reference(engine, checkpoint,
                                                                  scene_samples):
    model, _ = load_checkpoint(checkpoint)
    try:
        runner = make_runner(model, engine, threads=2)
    except EngineUnavailable as error:
        pytest.skip(str(error))
    reference = ReferenceModel(model)
    worst = 0.0
    for samples in scene_samples:
        for start in range(0, len(samples), 256):
            index = np.arange(start, min(start + 256, len(samples)))
            graph, _ = make_batch(samples, index, model.config)
            with torch.inference_mode():
                deviation = torch.linalg.vector_norm(runner(graph)[0] - reference(graph)[0],
                                                     dim=-1)
            worst = max(worst, float(deviation.max()))
    assert sum(len(s) for s in scene_samples) > 200
    assert worst <= CLOSENESS_M, f"{engine}: {worst:.4f} m from the FP32 reference"


def test_the_node_is_offered_every_engine_and_nothing_else():
    """Every engine the product has is one the node may be asked for (none is bench-only)."""
    assert NODE_ENGINES == ("auto",) + ENGINES


def test_an_engine_that_cannot_run_falls_back_to_torch_with_a_reason(monkeypatch):
    import builtins
    real_import = builtins.__import__

    def no_openvino(name, *args, **kwargs):
        if name == "openvino" or name.startswith("openvino."):
            raise ImportError("No module named 'openvino'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_openvino)
    model, _ = load_checkpoint(PACKAGED_SINGLE_NO_MAP)
    runner, note = runner_with_fallback(model, "openvino")
    assert runner.engine == "torch" and "openvino unavailable" in note
