"""Graph utilities on ONNX models: the detection head's float tail, file checks.

The head's float tail is found by graph position, not by node names (they
change with the exporter, onnxslim and onnxruntime's pre-processing): the
*prediction convolutions* are the Conv nodes with no Conv after them, and the
*decode* nodes are everything downstream of those (the concat of box,
objectness and class maps, flatten / transpose, sigmoids, grid add, stride
multiply, exp), plus the constant helpers that feed only the decode.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import onnx

from edgegrasp.export.errors import ExportError


@dataclass(frozen=True)
class HeadTail:
    """Node names of the head's last convolutions and of the decode arithmetic after them."""

    pred_convs: tuple[str, ...]
    decode_nodes: tuple[str, ...]
    #: output-channel counts of the prediction convs (4 box, 1 objectness, C classes per level)
    pred_channels: tuple[int, ...] = field(default=())

    @property
    def nodes(self) -> tuple[str, ...]:
        """Everything that stays in float: prediction convs and decode."""
        return self.pred_convs + self.decode_nodes


def _name_nodes(graph: onnx.GraphProto) -> None:
    """Give unnamed nodes unique names (quantization and block lists address nodes by name)."""
    used = {n.name for n in graph.node if n.name}
    for i, node in enumerate(graph.node):
        if not node.name:
            name = f"{node.op_type}_{i}"
            while name in used:
                name += "_"
            node.name = name
            used.add(name)


def ensure_node_names(model: onnx.ModelProto) -> onnx.ModelProto:
    _name_nodes(model.graph)
    return model


def _consumers(graph: onnx.GraphProto) -> dict[str, list[onnx.NodeProto]]:
    out: dict[str, list[onnx.NodeProto]] = {}
    for node in graph.node:
        for name in node.input:
            if name:
                out.setdefault(name, []).append(node)
    return out


def _descendants(start: Iterable[onnx.NodeProto], consumers: dict[str, list[onnx.NodeProto]]) -> list[onnx.NodeProto]:
    """Nodes reachable from the outputs of `start` (excluding `start` itself unless reached again)."""
    seen: dict[int, onnx.NodeProto] = {}
    stack = [n for s in start for o in s.output for n in consumers.get(o, [])]
    while stack:
        node = stack.pop()
        if id(node) in seen:
            continue
        seen[id(node)] = node
        stack.extend(c for o in node.output for c in consumers.get(o, []))
    return list(seen.values())


def _conv_out_channels(graph: onnx.GraphProto, node: onnx.NodeProto) -> int | None:
    inits = {i.name: i for i in graph.initializer}
    w = node.input[1] if len(node.input) > 1 else ""
    if w in inits:
        return int(inits[w].dims[0])
    # QDQ weights: DequantizeLinear(initializer) -> Conv
    for n in graph.node:
        if w in n.output and n.op_type == "DequantizeLinear" and n.input[0] in inits:
            return int(inits[n.input[0]].dims[0])
    return None


def find_head_tail(model: onnx.ModelProto, num_classes: int | None = None, levels: int | None = None) -> HeadTail:
    """The head's prediction convs and decode nodes (see module docstring).

    With num_classes and levels given, the result is checked: levels x
    (box 4, objectness 1, classes C) convolutions. Raises ExportError if the
    graph has no Conv at all or the structure does not match.
    """
    graph = model.graph
    _name_nodes(graph)
    consumers = _consumers(graph)
    convs = [n for n in graph.node if n.op_type in ("Conv", "QLinearConv", "ConvInteger")]
    if not convs:
        raise ExportError("model has no convolution: cannot locate the detection head")
    pred = []
    tail: dict[int, onnx.NodeProto] = {}
    for conv in convs:
        after = _descendants([conv], consumers)
        if not any(n.op_type in ("Conv", "QLinearConv", "ConvInteger") for n in after):
            pred.append(conv)
            for n in after:
                tail[id(n)] = n
    pred_ids = {id(n) for n in pred}
    # Helpers that feed only the decode (Constant, Shape of a pred output, grid arithmetic)
    # and depend on no convolution outside the tail are float too.
    producers = {o: n for n in graph.node for o in n.output}
    changed = True
    while changed:
        changed = False
        for node in graph.node:
            if id(node) in tail or id(node) in pred_ids:
                continue
            uses = [c for o in node.output for c in consumers.get(o, [])]
            if not uses or not all(id(c) in tail for c in uses):
                continue
            if any(o in {v.name for v in graph.output} for o in node.output):
                continue
            if _depends_on_body(node, producers, tail, pred_ids):
                continue
            tail[id(node)] = node
            changed = True
    channels = tuple(c for c in (_conv_out_channels(graph, n) for n in pred) if c is not None)
    if num_classes is not None and levels is not None:
        expected = sorted([4, 1, num_classes] * levels)
        if len(pred) != 3 * levels or sorted(channels) != expected:
            raise ExportError(
                f"cannot locate the detection head: expected {3 * levels} prediction convolutions with "
                f"{expected} output channels after the last other conv, found {len(pred)} with {sorted(channels)}"
            )
    order = {id(n): i for i, n in enumerate(graph.node)}
    return HeadTail(
        pred_convs=tuple(n.name for n in sorted(pred, key=lambda n: order[id(n)])),
        decode_nodes=tuple(n.name for n in sorted(tail.values(), key=lambda n: order[id(n)])),
        pred_channels=channels,
    )


def _depends_on_body(node: onnx.NodeProto, producers: dict, tail: dict, pred_ids: set) -> bool:
    """Whether `node` reads (transitively) from a node that is neither tail nor a constant helper."""
    stack, seen = [node], set()
    while stack:
        n = stack.pop()
        for name in n.input:
            p = producers.get(name)
            if p is None or id(p) in seen or id(p) in tail or id(p) in pred_ids:
                continue
            seen.add(id(p))
            if p.op_type == "Constant":
                continue
            return True
    return False


def op_counts(model: onnx.ModelProto) -> dict[str, int]:
    counts: dict[str, int] = {}
    for n in model.graph.node:
        counts[n.op_type] = counts.get(n.op_type, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: -kv[1]))


def external_data_tensors(model: onnx.ModelProto) -> list[str]:
    """Initializers whose data lives outside the model file."""
    return [t.name for t in model.graph.initializer if t.data_location == onnx.TensorProto.EXTERNAL]


def check_single_file(path: str | os.PathLike) -> None:
    """Raise ExportError unless `path` is one self-contained ONNX file (no external-data file)."""
    p = Path(path)
    model = onnx.load(str(p), load_external_data=False)
    ext = external_data_tensors(model)
    if ext:
        raise ExportError(f"{p}: {len(ext)} tensors are stored in an external-data file (e.g. {ext[0]!r})")


def check_model(model: onnx.ModelProto, what: str = "model") -> None:
    """onnx.checker (full check, with shape inference); ExportError on failure."""
    try:
        onnx.checker.check_model(model, full_check=True)
    except Exception as e:  # onnx raises ValidationError and InferenceError
        raise ExportError(f"{what}: onnx.checker failed: {str(e).strip().splitlines()[0][:300]}") from e


def topological_sort(model: onnx.ModelProto) -> onnx.ModelProto:
    """Reorder graph nodes so every node follows its producers (onnxruntime's float16 converter
    appends its input Casts at the end). Stable: keeps the original order where it can."""
    graph = model.graph
    nodes = list(graph.node)
    available = {i.name for i in graph.input} | {i.name for i in graph.initializer} | {""}
    producers: dict[str, int] = {}
    for idx, n in enumerate(nodes):
        for o in n.output:
            producers[o] = idx
    deps = []
    for n in nodes:
        # inputs of subgraphs are not considered (the models here have none)
        deps.append({producers[i] for i in n.input if i not in available and i in producers})
    users: dict[int, list[int]] = {}
    for idx, d in enumerate(deps):
        for p in d:
            users.setdefault(p, []).append(idx)
    remaining = [len(d) for d in deps]
    import heapq

    ready = [i for i, r in enumerate(remaining) if r == 0]
    heapq.heapify(ready)
    order = []
    while ready:
        i = heapq.heappop(ready)
        order.append(i)
        for u in users.get(i, []):
            remaining[u] -= 1
            if remaining[u] == 0:
                heapq.heappush(ready, u)
    if len(order) != len(nodes):
        raise ExportError("graph has a cycle: cannot sort its nodes")
    del graph.node[:]
    graph.node.extend(nodes[i] for i in order)
    return model


#: module scope of the detection head in the exporter's node names ("/head/cls_convs.0/...")
HEAD_SCOPE = "/head/"


def with_float_head(model: onnx.ModelProto, tail: HeadTail) -> HeadTail:
    """`tail` widened to every node of the head's module scope (its stems and branches too).

    The exporter names nodes by module path; a graph without such names (another
    exporter) keeps the position-found tail alone.
    """
    pred = set(tail.pred_convs)
    head = [n.name for n in model.graph.node if n.name.startswith(HEAD_SCOPE) and n.name not in pred]
    if not head:
        return tail
    decode = tuple(dict.fromkeys(tuple(tail.decode_nodes) + tuple(head)))
    return HeadTail(pred_convs=tail.pred_convs, decode_nodes=decode, pred_channels=tail.pred_channels)
