"""Self-contained HTML pages of a scene, without a meshcat server.

:class:`StaticTransport` is a transport (it has ``send(command)``) that keeps
the scene tree the way meshcat's server does (the last object and transform
per path, properties since the last object) and writes the same page as
``Visualizer.static_html()``: meshcat's bundled JavaScript inline and one
msgpack command per node, so the page opens offline in any browser.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping

import umsgpack
from meshcat.servers.tree import SceneTree, find_node, walk
from meshcat.servers.zmqserver import VIEWER_ROOT, create_command

from pft import FlowTube, State

from .scene import MAX_ELLIPSOIDS, send
from .view import SceneView

# The page template of meshcat 0.3.2's server (ZMQWebSocketBridge.handle_zmq, "get_scene").
_PAGE = """<!DOCTYPE html>
<html>
<head> <meta charset=utf-8> <title>{title}</title> </head>
<body>
<div id="meshcat-pane"></div>
<script>
{mainminjs}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
{commands}
</script>
<style>
body {{margin: 0; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
</style>
<script id="embedded-json"></script>
</body>
</html>
"""


class StaticTransport:
    """Collects commands into a scene tree; :meth:`html` renders the page."""

    def __init__(self) -> None:
        self.tree = SceneTree()
        self.n_sent = 0

    def send(self, command) -> None:
        data = command.lower()
        kind = data["type"]
        path = [p for p in data.get("path", "").split("/") if p]
        packed = umsgpack.packb(data)
        self.n_sent += 1
        if kind == "set_object":
            node = find_node(self.tree, path)
            node.object, node.properties = packed, []
        elif kind == "set_transform":
            find_node(self.tree, path).transform = packed
        elif kind == "set_property":
            find_node(self.tree, path).properties.append(packed)
        elif kind == "delete":
            if path:
                parent = find_node(self.tree, path[:-1])
                parent.pop(path[-1], None)
            else:
                self.tree = SceneTree()
        else:
            raise ValueError(f"command.type: unsupported in a static page: {kind!r}")

    def html(self, title: str = "pft") -> str:
        commands = []
        for node in walk(self.tree):
            if node.object is not None:
                commands.append(create_command(node.object))
            commands += [create_command(p) for p in node.properties]
            if node.transform is not None:
                commands.append(create_command(node.transform))
        with open(os.path.join(VIEWER_ROOT, "main.min.js"), encoding="utf-8") as f:
            js = f.read()
        return _PAGE.format(title=title, mainminjs=js, commands="".join(commands))


def tubes_html(tubes: Mapping[str, FlowTube], environment: State | None, *, title: str = "pft tubes",
               max_ellipsoids: int = MAX_ELLIPSOIDS) -> str:
    """The page showing ``tubes`` in ``environment`` with a legend of task colours."""
    if not tubes:
        raise ValueError("tubes: expected at least one tube, got none")
    view = SceneView(max_ellipsoids=max_ellipsoids)
    transport = StaticTransport()
    send(view.set_tubes(tubes, environment), transport)
    if environment is not None:
        send(view.set_state(environment), transport)
    send(view.legend(), transport)
    return transport.html(title)


def write_tubes_html(path: str | Path, tubes: Mapping[str, FlowTube], environment: State | None, **kwargs) -> Path:
    """Write :func:`tubes_html` to ``path``; returns the path."""
    path = Path(path)
    path.write_text(tubes_html(tubes, environment, **kwargs), encoding="utf-8")
    return path
