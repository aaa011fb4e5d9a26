"""Fold the GSConv channel shuffles of an exported graph into the convolution weights around them.

A GSConv ends in a 2-group channel shuffle, exported as Reshape [N, g, C/g, H, W]
-> Transpose (axes 1 and 2) -> Reshape [N, C, H, W]. It only reorders channels,
yet its 5-D transpose stops onnxruntime's layout passes (NCHWc blocks in FP32,
NHWC around QLinearConv in INT8) at every GSConv: each shuffle costs a reorder
out of the blocked layout, the transpose, and a reorder back (the optimised
INT8 yolo-gs graph held 55 Transposes, 5 once its 12 shuffles were folded).
On this project's CPU that made INT8 3-5 % and FP32 0.5-9 % faster
(`scripts/int8_variants.py`, weights/MODEL_CARD.md); a TensorRT engine is
spared the reshapes as well.

The reorder can go into the weights instead, exactly. Every tensor carries a
channel permutation `p` (logical channel j lives in actual channel p[j]):

- a shuffle's output is its input with the shuffle's index map composed in;
  the shuffle nodes go;
- ops that act per channel (elementwise ops, pooling, nearest resize,
  depthwise convs) keep one permutation across their inputs and output, so
  tensors they join form one class with one permutation;
- a channel concat's permutation is its inputs' permutations side by side;
- a dense convolution absorbs the permutation of its input (its weight's
  input channels are reordered) and produces its output in whatever order its
  class needs (its weight's rows and bias reordered): this is where a shuffle
  meeting an unshuffled tensor (the GS bottleneck's residual add) is resolved;
- anything else (graph outputs, reshapes, slices) needs the natural order.

A shuffle whose permutation cannot be resolved that way stays in the graph.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import onnx
from onnx import numpy_helper

from edgegrasp.export.graph import _consumers

#: ops that act on each channel on its own, whatever the channel order
_UNARY = {"Sigmoid", "Relu", "LeakyRelu", "HardSigmoid", "HardSwish", "Tanh", "Identity", "Elu", "Selu",
          "Softplus", "Exp", "Neg", "Abs", "Sqrt", "Erf", "Mish", "QuickGelu"}
_BINARY = {"Add", "Mul", "Sub", "Div"}
_POOL = {"MaxPool", "AveragePool", "GlobalMaxPool", "GlobalAveragePool"}


@dataclass
class _Shuffle:
    reshape1: onnx.NodeProto
    transpose: onnx.NodeProto
    reshape2: onnx.NodeProto
    index: np.ndarray  # output channel j = input channel index[j]

    @property
    def input(self) -> str:
        return self.reshape1.input[0]

    @property
    def output(self) -> str:
        return self.reshape2.output[0]


class _Graph:
    def __init__(self, model: onnx.ModelProto):
        g = model.graph
        self.graph = g
        self.inits = {t.name: t for t in g.initializer}
        self.consts = {n.output[0]: n for n in g.node if n.op_type == "Constant"}
        self.producer = {o: n for n in g.node for o in n.output}
        self.consumers = _consumers(g)
        self.outputs = {o.name for o in g.output}
        # channel counts of the 4-D tensors (shape inference on a copy: the model keeps its value_info)
        inferred = onnx.shape_inference.infer_shapes(model)
        self.channels: dict[str, int] = {}
        for vi in list(inferred.graph.value_info) + list(inferred.graph.input) + list(inferred.graph.output):
            dims = vi.type.tensor_type.shape.dim
            if len(dims) == 4 and dims[1].HasField("dim_value"):
                self.channels[vi.name] = dims[1].dim_value
        self.init_users: dict[str, int] = {}
        for n in g.node:
            for i in n.input:
                if i in self.inits:
                    self.init_users[i] = self.init_users.get(i, 0) + 1

    def const(self, name: str) -> np.ndarray | None:
        if name in self.inits:
            return numpy_helper.to_array(self.inits[name])
        node = self.consts.get(name)
        if node is not None:
            for a in node.attribute:
                if a.name == "value":
                    return numpy_helper.to_array(a.t)
        return None

    def attr(self, node: onnx.NodeProto, name: str, default=None):
        for a in node.attribute:
            if a.name == name:
                return onnx.helper.get_attribute_value(a)
        return default


def _find_shuffles(G: _Graph) -> list[_Shuffle]:
    found = []
    for t in G.graph.node:
        if t.op_type != "Transpose" or list(G.attr(t, "perm", [])) != [0, 2, 1, 3, 4]:
            continue
        r1 = G.producer.get(t.input[0])
        users = G.consumers.get(t.output[0], [])
        if r1 is None or r1.op_type != "Reshape" or len(users) != 1 or users[0].op_type != "Reshape":
            continue
        r2 = users[0]
        if len(G.consumers.get(r1.output[0], [])) != 1 or t.output[0] in G.outputs or r1.output[0] in G.outputs:
            continue
        s1, s2 = G.const(r1.input[1]), G.const(r2.input[1])
        if s1 is None or s2 is None or s1.shape != (5,) or s2.shape != (4,):
            continue
        _, g, c, h, w = (int(v) for v in s1)
        if g < 1 or c < 1 or [int(v) for v in s2[1:]] != [g * c, h, w] or int(s2[0]) != int(s1[0]):
            continue
        found.append(_Shuffle(r1, t, r2, np.arange(g * c).reshape(g, c).T.reshape(-1)))
    return found


class _Classes:
    """Union-find over tensor names: tensors joined by per-channel ops share one permutation."""

    def __init__(self):
        self.parent: dict[str, str] = {}

    def find(self, x: str) -> str:
        self.parent.setdefault(x, x)
        while self.parent[x] != x:
            self.parent[x] = self.parent[self.parent[x]]
            x = self.parent[x]
        return x

    def union(self, a: str, b: str) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[rb] = ra


def _conv_params(G: _Graph, n: onnx.NodeProto) -> bool:
    """A Conv whose weight (and bias) are initializers: the ones whose channels can be reordered."""
    if n.op_type != "Conv" or n.input[1] not in G.inits:
        return False
    return not (len(n.input) > 2 and n.input[2] and n.input[2] not in G.inits)


def _dense_conv(G: _Graph, n: onnx.NodeProto) -> bool:
    return _conv_params(G, n) and int(G.attr(n, "group", 1)) == 1


def _depthwise_conv(G: _Graph, n: onnx.NodeProto) -> bool:
    if not _conv_params(G, n):
        return False
    w, group = G.inits[n.input[1]], int(G.attr(n, "group", 1))
    return group > 1 and w.dims[0] == group and w.dims[1] == 1


def _channelwise_inputs(G: _Graph, n: onnx.NodeProto) -> list[str] | None:
    """The inputs of `n` that share its output's channel order, or None when `n` does not act per channel.

    Every such input must be a 4-D tensor with the output's channel count (no broadcast over channels).
    """
    if n.op_type in _UNARY or n.op_type in _POOL:
        ins = [n.input[0]]
    elif n.op_type == "Clip":
        if any(i and (G.const(i) is None or G.const(i).size != 1) for i in n.input[1:]):
            return None
        ins = [n.input[0]]
    elif n.op_type in _BINARY:
        ins = []
        for i in n.input:
            c = G.const(i)
            if c is None:
                ins.append(i)
            elif c.size != 1:
                return None  # a per-channel constant would need reordering too
    elif n.op_type == "Resize":
        scales = G.const(n.input[2]) if len(n.input) > 2 and n.input[2] else None
        if G.attr(n, "mode", b"nearest") != b"nearest" or scales is None or scales.size < 2 \
                or not np.allclose(scales[:2], 1.0):
            return None
        ins = [n.input[0]]
    elif _depthwise_conv(G, n):
        ins = [n.input[0]]
    else:
        return None
    c = G.channels.get(n.output[0])
    if not ins or c is None or any(G.channels.get(i) != c for i in ins):
        return None
    return ins


@dataclass
class _Solution:
    classes: _Classes
    perms: dict[str, np.ndarray]  # class root -> permutation (identity classes left out)

    def of(self, tensor: str) -> np.ndarray | None:
        return self.perms.get(self.classes.find(tensor))


def _solve(G: _Graph, folded: list[_Shuffle], kept: list[_Shuffle]) -> _Solution | None:
    """The channel order of every tensor once `folded` go (`kept` stay), or None when that cannot work."""
    kept_ids = {id(x) for s in kept for x in (s.reshape1, s.transpose, s.reshape2)}
    reshape1_ids = {id(s.reshape1) for s in folded}
    cls = _Classes()
    channelwise: dict[int, list[str]] = {}
    for n in G.graph.node:
        ins = None if id(n) in kept_ids else _channelwise_inputs(G, n)
        if ins:
            channelwise[id(n)] = ins
            for i in ins:
                cls.union(n.output[0], i)
    concats = [n for n in G.graph.node if n.op_type == "Concat" and int(G.attr(n, "axis", 0)) == 1
               and id(n) not in kept_ids]
    concat_ids = {id(n) for n in concats}

    # Permutations come from the folded shuffles and flow through concats. A class can be fed from
    # further down the graph (a residual add), so iterate to a fixed point.
    perms: dict[str, np.ndarray] = {}
    for _ in range(len(folded) + len(concats) + 2):
        new: dict[str, np.ndarray] = {}

        def put(tensor: str, p: np.ndarray) -> bool:
            root = cls.find(tensor)
            if root in new and not np.array_equal(new[root], p):
                return False
            new[root] = p
            return True

        for s in folded:
            p_in = perms.get(cls.find(s.input))
            if not put(s.output, s.index if p_in is None else p_in[s.index]):
                return None
        for n in concats:
            sizes = [G.channels.get(i) for i in n.input]
            if None in sizes:
                if any(cls.find(i) in perms for i in n.input):
                    return None
                continue
            offsets = np.cumsum([0] + sizes[:-1])
            parts = [o + perms.get(cls.find(i), np.arange(c)) for i, c, o in zip(n.input, sizes, offsets)]
            if not put(n.output[0], np.concatenate(parts)):
                return None
        new = {k: v for k, v in new.items() if not np.array_equal(v, np.arange(v.size))}
        if new.keys() == perms.keys() and all(np.array_equal(new[k], perms[k]) for k in new):
            break
        perms = new
    else:
        return None
    sol = _Solution(cls, perms)
    # identity concats / shuffles that disagree with a permuted class were caught by put(); now check
    # that everything around a reordered tensor can take the new order
    shuffle_outputs = {s.output for s in folded}
    for tensor in list(cls.parent):
        if sol.of(tensor) is None:
            continue
        prod = G.producer.get(tensor)
        if prod is None or tensor in G.outputs or id(prod) in kept_ids:
            return None
        if not (id(prod) in channelwise or _dense_conv(G, prod) or tensor in shuffle_outputs or id(prod) in concat_ids):
            return None
        for c in G.consumers.get(tensor, []):
            ok = (tensor in channelwise.get(id(c), ()) or (_dense_conv(G, c) and c.input[0] == tensor)
                  or id(c) in concat_ids or id(c) in reshape1_ids)
            if not ok:
                return None
    return sol


def fold_channel_shuffles(model: onnx.ModelProto) -> tuple[onnx.ModelProto, int]:
    """Fold `model`'s channel shuffles into its conv weights, in place; returns it and how many went."""
    G = _Graph(model)
    shuffles = _find_shuffles(G)
    if not shuffles:
        return model, 0
    folded, sol = shuffles, _solve(G, shuffles, [])
    if sol is None:  # greedy: fold each shuffle that can go together with those already folded
        folded = []
        for s in shuffles:
            trial = folded + [s]
            if _solve(G, trial, [x for x in shuffles if x not in trial]) is not None:
                folded = trial
        sol = _solve(G, folded, [x for x in shuffles if x not in folded]) if folded else None
    if sol is None:
        return model, 0
    _apply(G, folded, sol)
    return model, len(folded)


def _inverse(p: np.ndarray) -> np.ndarray:
    return np.argsort(p)


def _set_init(G: _Graph, node: onnx.NodeProto, slot: int, array: np.ndarray) -> None:
    """Replace input `slot`'s initializer of `node` (a private copy when other nodes share it)."""
    name = node.input[slot]
    if G.init_users.get(name, 0) > 1:
        new = f"{name}_unshuffled_{node.name or id(node)}"
        G.graph.initializer.append(numpy_helper.from_array(array, new))
        G.init_users[name] -= 1
        G.init_users[new] = 1
        node.input[slot] = new
        G.inits[new] = G.graph.initializer[-1]
        return
    t = G.inits[name]
    t.CopyFrom(numpy_helper.from_array(np.ascontiguousarray(array), name))


def _apply(G: _Graph, folded: list[_Shuffle], sol: _Solution) -> None:
    for n in G.graph.node:
        if not (_dense_conv(G, n) or _depthwise_conv(G, n)):
            continue
        w = numpy_helper.to_array(G.inits[n.input[1]])
        has_b = len(n.input) > 2 and bool(n.input[2])
        p_out = sol.of(n.output[0])
        # a depthwise conv shares its input's class: reordering its filters is all it needs
        p_in = sol.of(n.input[0]) if _dense_conv(G, n) else None
        if p_in is not None:
            w = w[:, _inverse(p_in)]
        if p_out is not None:
            w = w[_inverse(p_out)]
            if has_b:
                _set_init(G, n, 2, numpy_helper.to_array(G.inits[n.input[2]])[_inverse(p_out)])
        if p_in is not None or p_out is not None:
            _set_init(G, n, 1, w)
    # bypass the shuffles: their consumers read the unshuffled tensor
    drop = set()
    for s in folded:
        for c in G.consumers.get(s.output, []):
            for k, i in enumerate(c.input):
                if i == s.output:
                    c.input[k] = s.input
        drop.update({id(s.reshape1), id(s.transpose), id(s.reshape2)})
    keep = [n for n in G.graph.node if id(n) not in drop]
    del G.graph.node[:]
    G.graph.node.extend(keep)
    used = {i for n in G.graph.node for i in n.input}
    for t in [t for t in G.graph.initializer if t.name not in used]:
        G.graph.initializer.remove(t)
    dropped = {s.reshape1.output[0] for s in folded} | {s.transpose.output[0] for s in folded} | {s.output for s in folded}
    for vi in [vi for vi in G.graph.value_info if vi.name in dropped]:
        G.graph.value_info.remove(vi)
