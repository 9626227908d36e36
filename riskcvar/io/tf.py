"""Static transforms (``/tf_static``): a tree of frames, walked both ways."""

from __future__ import annotations

from collections import deque

import numpy as np

from riskcvar.frames import invert


def static_transform(
    edges: dict[tuple[str, str], np.ndarray], parent: str, child: str
) -> np.ndarray | None:
    """``parent_T_child`` through a tree of ``(parent, child) -> parent_T_child`` edges (walked
    both ways), None when the frames are not connected."""
    graph: dict[str, list[tuple[str, np.ndarray]]] = {}
    for (a, b), T in edges.items():
        graph.setdefault(a, []).append((b, T))
        graph.setdefault(b, []).append((a, invert(T)))
    todo, seen = deque([(parent, np.eye(4))]), {parent}
    while todo:
        frame, T = todo.popleft()
        if frame == child:
            return T
        for nxt, step in graph.get(frame, []):
            if nxt not in seen:
                seen.add(nxt)
                todo.append((nxt, T @ step))
    return None
