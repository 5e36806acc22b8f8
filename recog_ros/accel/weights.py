"""
The network's weights in the layouts the kernels take, read by the stages' names.

This is the only module that reads the network's parameters for the accelerator. Every layer is
reached by name (:func:`stage`: ``map_encoder.conv.conv1``, ``fc3``, ``decoder``, ...) and every
column by what it means (``ReCoG.type_column``), never by position, so a network whose layers are
renamed or moved fails here with the name it misses instead of computing with the wrong weights.
The layouts are built once, when a model is prepared (``runner.PreparedModel``).
"""
from __future__ import annotations

import numpy as np
import torch
from torch.nn import functional as F

from .blas import tensor_kernel_array
from ..common.errors import RecogError
from ..model.network import INPUT_SCALE, MapEncoder, ReCoG


class StageMissing(RecogError):
    """The network has no stage of the name the accelerator reads (renamed or removed)."""


def stage(module, path: str):
    """``module``'s sub-module or parameter at the dotted ``path``, or StageMissing naming it."""
    found = module
    for name in path.split("."):
        if not hasattr(found, name):
            raise StageMissing(f"{type(module).__name__} has no stage {path!r} (no {name!r} in "
                               f"{type(found).__name__}): the accelerator reads the network's "
                               "weights by name (recog_ros/accel/weights.py)")
        found = getattr(found, name)
    return found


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
    a, c = None, None
    convs = []
    for conv_name, bn_name in encoder.BLOCKS:
        layer, bn = stage(encoder, f"conv.{conv_name}"), stage(encoder, f"conv.{bn_name}")
        weight, bias = layer.weight, layer.bias
        if a is not None:
            bias = bias + (weight * c[None, :, None, None]).sum((1, 2, 3))
            weight = weight * a[None, :, None, None]
        convs.append((weight, bias, layer.stride))
        a = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        c = bn.bias - bn.running_mean * a
    fc = stage(encoder, "fc.hidden")
    # the last map's pixels; Flatten is channel-major
    area = fc.in_features // convs[-1][0].shape[0]
    a, c = a.repeat_interleave(area), c.repeat_interleave(area)
    return convs, (fc.weight * a, fc.bias + fc.weight @ c)


def history_encoder(model: ReCoG) -> dict:
    """Emb (input scale folded in) and RNN_enc's weights for ``gru_kernels.gru_last_state``."""
    e, embed = stage(model, "encoder"), stage(model, "embed")
    bias, b_hn = fold_hidden_bias(e.bias_ih_l0, e.bias_hh_l0)
    return {"embed_w": (embed.weight * INPUT_SCALE).t().contiguous(),
            "embed_b": embed.bias.detach().clone(),
            "bias": tensor_kernel_array(bias), "w_ih": e.weight_ih_l0.detach().t().clone(),
            "w_hh": tensor_kernel_array(e.weight_hh_l0.t()),
            "b_hn": tensor_kernel_array(b_hn)}


def decoder(model: ReCoG) -> dict:
    """RNN_dec's two layers for ``gru_kernels.gru2_constant_input``."""
    d = stage(model, "decoder")
    bias0, b_hn0 = fold_hidden_bias(d.bias_ih_l0, d.bias_hh_l0)
    bias1, b_hn1 = fold_hidden_bias(d.bias_ih_l1, d.bias_hh_l1)
    return {"bias0": bias0.clone(), "w_ih0": d.weight_ih_l0.detach().t().clone(),
            "b_hn0": tensor_kernel_array(b_hn0), "b_hn1": tensor_kernel_array(b_hn1),
            "bias1": tensor_kernel_array(bias1),
            "w_hh1": tensor_kernel_array(d.weight_hh_l1.t()),
            "w_shared": tensor_kernel_array(torch.cat([d.weight_hh_l0, d.weight_ih_l1]).t())}


def gat_parts(conv) -> tuple:
    """Return a one-head GATConv's weight (out, in), attention vectors, bias and slope."""
    return (stage(conv, "lin.weight").detach(), stage(conv, "att_src").detach().reshape(-1),
            stage(conv, "att_dst").detach().reshape(-1), stage(conv, "bias").detach(),
            stage(conv, "negative_slope"))


def graph_part(model: ReCoG, leaky_slope: float) -> dict:
    """Both GAT layers and FC3 in the layouts ``graph_kernels.graph_part`` takes."""
    w1, src1, dst1, b1, gat_slope1 = gat_parts(stage(model, "gnn1"))
    w2, src2, dst2, b2, gat_slope2 = gat_parts(stage(model, "gnn2"))
    fc3 = stage(model, "fc3")
    feature = model.config.feature
    array = tensor_kernel_array
    return {"w1t": array(w1[:, :feature].t()),
            "w1_vehicle": array(w1[:, model.type_column("vehicle")]),
            "w1_map": array(w1[:, model.type_column("map")]), "src1": array(src1),
            "dst1": array(dst1), "b1": array(b1), "gat_slope1": np.float32(gat_slope1),
            "w2t": array(w2.t()), "src2": array(src2), "dst2": array(dst2), "b2": array(b2),
            "gat_slope2": np.float32(gat_slope2),
            # the map node's layer-2 value: it has no in-edge, so layer 1 leaves it the bias
            "y_map": array(F.leaky_relu(b1, leaky_slope) @ w2.t()),
            "fc3t": array(fc3.weight.t()), "fc3_b": array(fc3.bias),
            "slope": np.float32(leaky_slope)}
