"""The one YAML loader of the project: every config file (controller, plant, safety, node,
inject specs, the re-run config of ``replay``) is parsed here, through :func:`load_text`.

``yaml.safe_load`` alone is not safe against a hostile or careless file. This loader adds:

* a size cap (:data:`MAX_CONFIG_BYTES`, checked by the caller that reads the file);
* an alias expansion budget: aliases may add at most :data:`MAX_ALIAS_EXTRA_NODES` nodes to the
  document as the consumers see it (expanded), so a "billion laughs" file of a few KB is refused
  while composing, in milliseconds, before anything walks or prints the exponential tree;
* no recursive aliases (``&a [*a]``: a cyclic value) and at most :data:`MAX_DEPTH` nesting
  levels (PyYAML composes recursively: deeper input would end in a RecursionError);
* duplicate mapping keys are an error naming both lines (YAML says keys are unique; PyYAML keeps
  the last one silently);
* a value its constructor cannot build (an integer beyond Python's digit limit, an impossible
  date, a bad explicit tag) is an error naming the line, not a ``ValueError``.

Every problem is a :class:`~brdct_hil.errors.ConfigError` naming the source and line.
"""

from __future__ import annotations

from typing import Any

import yaml
from yaml.events import AliasEvent
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from brdct_hil.errors import ConfigError, shown

__all__ = ["MAX_ALIAS_EXTRA_NODES", "MAX_CONFIG_BYTES", "MAX_DEPTH", "load_text"]

#: Largest config file read [bytes]: 1 MiB. The shipped configs are 1-6 KB; a generated
#: inject-spec list of ten thousand faults stays below 1 MiB.
MAX_CONFIG_BYTES = 1 << 20
#: Nodes that aliases may add to the expanded document. Sharing one block of a few dozen keys
#: between sections (the usual use of anchors) adds tens to hundreds.
MAX_ALIAS_EXTRA_NODES = 10_000
#: Deepest nesting of collections. The shipped configs nest 4 levels.
MAX_DEPTH = 50

_MERGE_TAG = "tag:yaml.org,2002:merge"


class _SafeLoader(yaml.SafeLoader):
    """SafeLoader with the limits of the module doc; ``source`` names the file in errors."""

    def __init__(self, stream: str, source: str) -> None:
        super().__init__(stream)
        self.source = source
        self._open_anchors: list[str | None] = []
        self._expanded: dict[int, int] = {}  # id(node) -> its size with aliases expanded
        self._distinct = 0

    def _fail(self, node_or_mark: Any, problem: str) -> ConfigError:
        mark = getattr(node_or_mark, "start_mark", node_or_mark)
        return ConfigError(f"{self.source}: line {mark.line + 1}: {problem}")

    def compose_node(self, parent: Node | None, index: Any) -> Node:
        event = self.peek_event()
        if self.check_event(AliasEvent):
            if event.anchor in self._open_anchors:
                raise self._fail(event, f"alias *{shown(event.anchor)} refers to a node that contains it (recursive alias)")
            return super().compose_node(parent, index)  # type: ignore[no-any-return]
        if len(self._open_anchors) >= MAX_DEPTH:
            raise self._fail(event, f"nested deeper than {MAX_DEPTH} levels")
        self._open_anchors.append(getattr(event, "anchor", None))
        try:
            node: Node = super().compose_node(parent, index)
        finally:
            self._open_anchors.pop()
        self._distinct += 1
        size = 1 + sum(self._expanded.get(id(child), 1) for child in _children(node))
        self._expanded[id(node)] = size
        if size - self._distinct > MAX_ALIAS_EXTRA_NODES:
            raise self._fail(node, f"aliases expand the document by more than {MAX_ALIAS_EXTRA_NODES} nodes (refused: alias bomb?)")
        return node

    def construct_object(self, node: Node, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep)
        except (ValueError, TypeError, OverflowError) as exc:
            raise self._fail(node, f"cannot read the value: {_clip(str(exc))}") from None

    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict[Any, Any]:  # type: ignore[override]
        if isinstance(node, MappingNode):
            first: dict[Any, int] = {}
            for key_node, _ in node.value:
                if not isinstance(key_node, ScalarNode) or key_node.tag == _MERGE_TAG:
                    continue
                key = self.construct_object(key_node)
                line = key_node.start_mark.line + 1
                if key in first:
                    raise self._fail(key_node, f"duplicate key {shown(key)} (first on line {first[key]})")
                first[key] = line
        return super().construct_mapping(node, deep)  # type: ignore[no-any-return]


def _clip(text: str, limit: int = 160) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _children(node: Node) -> list[Node]:
    if isinstance(node, SequenceNode):
        return list(node.value)
    if isinstance(node, MappingNode):
        return [n for pair in node.value for n in pair]
    return []


def load_text(text: str, source: str) -> Any:
    """Parse one YAML document with the limits of the module doc; ConfigError names ``source``."""
    loader = None
    try:
        loader = _SafeLoader(text, source)  # the reader checks the characters here
        return loader.get_single_data()
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1} column {mark.column + 1}:" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{source}:{where} YAML syntax error: {_clip(problem)}") from None
    finally:
        if loader is not None:
            loader.dispose()
