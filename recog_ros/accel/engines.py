"""
Inference engines for a loaded ReCoG: the same stages run by ONNX Runtime, OpenVINO or torch.

The network's dense parts (history encoder: Emb, RNN_enc, FC1; map encoder: the CNN; decoder:
RNN_dec, FC4) are exported once, when the runner is made; the graph part (over each tick's own
graph: ``runner.GraphStage``, the torch engine's) and the final paths with a K-mode model's
small scoring head (``ReCoG.outputs``) stay in torch, where export does not serve. Every
runner has ``config``, ``describe()`` and ``__call__(graph) -> ((B, K, Tf, 2) paths, (B, K)
logits)``, like ``runner.PreparedModel``.

Engines (``ENGINES``), each FP32 and each checked against the reference (``CLOSENESS_M``):

- ``torch``: ``runner.PreparedModel`` (compiled kernels, folded BatchNorm).
- ``reference``: the network's own modules.
- ``openvino``: OpenVINO's CPU plugin at FP32 inference precision.
- ``onnxruntime``: ONNX Runtime's CPU execution provider.
- ``torch_compile``: the dense stages through ``torch.compile``.

``auto`` is ``AUTO_ENGINE``, the engine ``docs/benchmarks.md`` measured fastest.
"""
from __future__ import annotations

import io
import threading

import numpy as np
import torch
from torch import nn
from torch_geometric.data import Batch

from .runner import GraphStage, PreparedModel, ReferenceModel
from .settings import KernelSettings
from ..common.frames import PATCH_PX
from ..model.network import INPUT_DIMS, ReCoG

ENGINES = ("torch", "reference", "openvino", "onnxruntime", "torch_compile")
# what the node may be asked for (the ``engine`` parameter)
NODE_ENGINES = ("auto",) + ENGINES
AUTO_ENGINE = "torch"
CLOSENESS_M = 0.05  # every engine's paths stay this close to the FP32 reference, at every point


class EngineUnavailable(RuntimeError):
    """The engine's package is not installed or cannot run here."""


class _Stage(nn.Module):
    """One of the network's stage methods (``encode_histories``, ``decode``) as a module."""

    def __init__(self, model: ReCoG, method: str):
        super().__init__()
        self.model = model
        self.method = method

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return getattr(self.model, self.method)(x)


def _stages(model: ReCoG) -> dict[str, tuple[nn.Module, torch.Tensor]]:
    """Return the exported stages with example inputs (batch 8): name -> (module, example)."""
    c = model.config
    decoder_in = model.decoder.input_size
    stages = {"encoder": (_Stage(model, "encode_histories"),
                          torch.zeros(8, c.th, INPUT_DIMS[c.inputs])),
              "decoder": (_Stage(model, "decode"), torch.zeros(8, decoder_in))}
    if c.variant == "GH":
        stages["map"] = (model.map_encoder, torch.zeros(8, PATCH_PX, PATCH_PX))
    return stages


class _StagedRunner:
    """Runs the network's stages, the dense ones through ``self._run(name, array)``."""

    engine = ""
    reads_listed_patches = False

    def __init__(self, model: ReCoG, kernels: KernelSettings = KernelSettings()):
        self.model = model.eval()
        self.config = model.config
        self.graph = GraphStage(model, kernels)

    @property
    def reads_star_graph(self) -> bool:
        """Whether ``graph`` may be a ``graph.StarGraph`` (``GraphStage.reads_star_graph``)."""
        return self.graph.reads_star_graph

    def describe(self) -> str:
        return (f"engine {self.engine}: encoders and decoder exported, graph layers: "
                f"{self.graph.describe()}")

    def _run(self, name: str, x: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def __call__(self, graph: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        model = self.model
        with torch.inference_mode():
            features = self._run("encoder", graph.histories)
            map_features = (self._run("map", graph.patches) if self.config.variant == "GH"
                            else None)
            decoder_input = self.graph(graph, features, map_features)
            return model.outputs(graph, decoder_input, self._run("decoder", decoder_input))


class OpenVinoModel(_StagedRunner):
    """The dense stages compiled by OpenVINO for the CPU at FP32 inference precision."""

    engine = "openvino"

    def __init__(self, model: ReCoG, threads: int = 1, kernels: KernelSettings = KernelSettings()):
        super().__init__(model, kernels)
        try:
            import openvino as ov
        except ImportError as error:
            raise EngineUnavailable(f"openvino is not installed ({error})") from None
        core = ov.Core()
        options = {"INFERENCE_PRECISION_HINT": "f32", "PERFORMANCE_HINT": "LATENCY",
                   "INFERENCE_NUM_THREADS": max(1, int(threads)), "NUM_STREAMS": 1}
        self._compiled = {}
        for name, (module, example) in _stages(model).items():
            shape = [-1, *example.shape[1:]]
            converted = ov.convert_model(module, example_input=example, input=[shape])
            self._compiled[name] = core.compile_model(converted, "CPU", options)
        hint = self._compiled["encoder"].get_property("INFERENCE_PRECISION_HINT")
        self.precision = hint.get_type_name() if hasattr(hint, "get_type_name") else str(hint)
        self._local = threading.local()  # one infer request per stage per calling thread

    def describe(self) -> str:
        return (f"engine {self.engine} (inference precision {self.precision}): encoders and "
                f"decoder compiled by OpenVINO, graph layers: {self.graph.describe()}")

    def _run(self, name: str, x: torch.Tensor) -> torch.Tensor:
        requests = getattr(self._local, "requests", None)
        if requests is None:
            requests = self._local.requests = {k: c.create_infer_request()
                                               for k, c in self._compiled.items()}
        out = requests[name].infer([np.ascontiguousarray(x.numpy())], share_inputs=True)
        return torch.from_numpy(np.array(out[0], copy=True))


class OnnxRuntimeModel(_StagedRunner):
    """The dense stages exported to ONNX and run by ONNX Runtime's CPU execution provider."""

    engine = "onnxruntime"

    def __init__(self, model: ReCoG, threads: int = 1, kernels: KernelSettings = KernelSettings()):
        super().__init__(model, kernels)
        try:
            import onnxruntime as ort
        except ImportError as error:
            raise EngineUnavailable(f"onnxruntime is not installed ({error})") from None
        options = ort.SessionOptions()
        options.intra_op_num_threads = max(1, int(threads))
        options.inter_op_num_threads = 1
        self._sessions = {}
        for name, (module, example) in _stages(model).items():
            buffer = io.BytesIO()
            torch.onnx.export(module, (example,), buffer, input_names=["x"], output_names=["y"],
                              dynamic_axes={"x": {0: "batch"}, "y": {0: "batch"}},
                              opset_version=17, dynamo=False)
            self._sessions[name] = ort.InferenceSession(buffer.getvalue(), options,
                                                        providers=["CPUExecutionProvider"])

    def _run(self, name: str, x: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(self._sessions[name].run(None, {"x": x.numpy()})[0])


class TorchCompileModel(_StagedRunner):
    """The network's dense stages through ``torch.compile`` (dynamic batch size)."""

    engine = "torch_compile"

    def __init__(self, model: ReCoG, kernels: KernelSettings = KernelSettings()):
        super().__init__(model, kernels)
        self._compiled = {name: torch.compile(module, dynamic=True)
                          for name, (module, _) in _stages(model).items()}

    def describe(self) -> str:
        return (f"engine {self.engine}: the network's dense stages through torch.compile, graph "
                f"layers: {self.graph.describe()}")

    def _run(self, name: str, x: torch.Tensor) -> torch.Tensor:
        return self._compiled[name](x)


def make_runner(model: ReCoG, engine: str = "torch", threads: int = 1,
                kernels: KernelSettings = KernelSettings()):
    """
    Build the runner of ``engine`` for ``model``; raise EngineUnavailable if it cannot run.

    ``threads`` is the engine's own thread count per call (OpenVINO, ONNX Runtime); ``kernels``
    the accelerator's switches (``settings.KernelSettings``).
    """
    if engine == "auto":
        engine = AUTO_ENGINE
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}, expected one of {ENGINES}")
    if engine in ("openvino", "onnxruntime"):
        if next(model.parameters()).device.type != "cpu":
            raise EngineUnavailable(f"{engine} runs on the CPU; the model is on "
                                    f"{next(model.parameters()).device}")
        if model.config.rnn != "gru":
            raise EngineUnavailable(f"{engine}: exported for GRU models only")
    if engine == "torch":
        return PreparedModel(model, kernels)
    if engine == "reference":
        return ReferenceModel(model)
    if engine == "openvino":
        return OpenVinoModel(model, threads, kernels)
    if engine == "onnxruntime":
        return OnnxRuntimeModel(model, threads, kernels)
    return TorchCompileModel(model, kernels)


def runner_with_fallback(model: ReCoG, engine: str, threads: int = 1,
                         kernels: KernelSettings = KernelSettings()):
    """(runner, None) or, when ``engine`` cannot run here, (the torch runner, why not)."""
    try:
        return make_runner(model, engine, threads, kernels), None
    except EngineUnavailable as error:
        return PreparedModel(model, kernels), f"engine {engine} unavailable, using torch: {error}"
