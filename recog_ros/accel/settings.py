"""
Which kernels a prepared model uses: the one place for the accelerator's switches.

A runner is made with a :class:`KernelSettings` (``runner.PreparedModel``,
``engines.make_runner``); nothing is read from the environment. The defaults are what the node
runs; the other values exist so that each kernel can be compared with the network's own stage
(``recog bench`` and the tests).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class KernelSettings:
    """
    Switches of the compiled kernels, all on by default.

    ``lit_first_conv``: the map encoder's first convolution over the patches' lit pixels while
    few are lit (``map_kernels``), else dense. ``compiled_graph``: the graph part (both GAT
    layers and FC3) as one compiled call (``graph_kernels``), else the network's own PyG layers.
    ``compiled_gru``: the encoder's and decoder's GRU loops compiled (``gru_kernels``), else the
    network's ``nn.GRU`` modules.
    """

    lit_first_conv: bool = True
    compiled_graph: bool = True
    compiled_gru: bool = True

    @classmethod
    def parse(cls, text: str) -> "KernelSettings":
        """Read ``name=on|off`` pairs separated by commas (``recog bench --kernels``)."""
        values = {}
        names = cls.__dataclass_fields__
        for item in filter(None, (part.strip() for part in text.split(","))):
            name, _, value = item.partition("=")
            if name not in names or value not in ("on", "off"):
                raise ValueError(f"kernel setting {item!r}: expected NAME=on|off with NAME one of "
                                 f"{', '.join(names)}")
            values[name] = value == "on"
        return cls(**values)

    def describe(self) -> str:
        off = [name for name in self.__dataclass_fields__ if not getattr(self, name)]
        return "kernels: all on" if not off else f"kernels off: {', '.join(off)}"
