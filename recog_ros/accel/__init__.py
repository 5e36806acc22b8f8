"""
The accelerator layer: a loaded ReCoG made fast for inference, apart from the paper's network.

``model`` is the network as the paper writes it; this layer runs the same stages faster and owns
everything that is about speed, not about the model:

- ``runner``: :class:`runner.PreparedModel`, a checkpoint's network with its weight layouts
  built once (folded biases and BatchNorm, transposed products) and its stages on the compiled
  kernels below; :class:`runner.ReferenceModel`, the network's own modules, the yardstick;
- ``weights``: the only code that reads the network's weights, by the stages' names
  (``weights.stage``), never by position;
- ``gru_kernels``, ``map_kernels``, ``graph_kernels``: the GRU step loops, the map encoder's
  first convolution over lit pixels and the graph part, compiled with Numba;
- ``blas``: the one matrix product every kernel calls;
- ``engines``: the same stages on ONNX Runtime, OpenVINO or ``torch.compile`` (the ``engine``
  parameter);
- ``settings``: :class:`settings.KernelSettings`, the one place for the kernel switches.
"""
