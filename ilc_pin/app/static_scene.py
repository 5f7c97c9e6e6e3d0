"""A Meshcat scene recorded in this process, for a self-contained HTML page.

meshcat-python writes a static page by asking its server for it: a
subprocess (Python with tornado and ZeroMQ) that keeps the scene tree of
every command it was sent and inlines it with the viewer's JavaScript.
Starting, feeding and stopping that server took 0.3 s of the 0.5 s that
``viewer.html`` cost a run. :class:`SceneRecorder` is a window for a
:class:`meshcat.Visualizer` that keeps the same tree itself, by the server's
rules (meshcat.servers.zmqserver, ``handle_zmq``), and builds the same page
from it, byte for byte, without a server: ``meshcat.Visualizer(window=
SceneRecorder())``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import umsgpack
from meshcat.servers.tree import SceneTree, find_node, walk
from meshcat.servers.zmqserver import VIEWER_ROOT, create_command

PAGE = """
                <!DOCTYPE html>
                <html>
                    <head> <meta charset=utf-8> <title>MeshCat</title> </head>
                    <body>
                        <div id="meshcat-pane">
                        </div>
                        <script>
                            {mainminjs}
                        </script>
                        <script>
                            var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
                            {commands}
                        </script>
                         <style>
                            body {{margin: 0; }}
                            #meshcat-pane {{
                                width: 100vw;
                                height: 100vh;
                                overflow: hidden;
                            }}
                        </style>
                        <script id="embedded-json"></script>
                    </body>
                </html>
            """  # noqa: E501 (the server's page, its whitespace and its long line included)
"""The page meshcat's server writes for ``get_scene`` (meshcat 0.3), with the same whitespace."""


class SceneRecorder:
    """A Meshcat window that records the scene instead of sending it to a server."""

    def __init__(self) -> None:
        self.tree = SceneTree()

    def send(self, command: Any) -> None:
        """Apply one Meshcat command to the scene tree, as the server does."""
        data = command.lower()
        kind = data["type"]
        path = [part for part in data["path"].split("/") if part]
        packed = umsgpack.packb(data)
        if kind == "set_transform":
            find_node(self.tree, path).transform = packed
        elif kind == "set_object":
            node = find_node(self.tree, path)
            node.object, node.properties = packed, []
        elif kind == "set_property":
            find_node(self.tree, path).properties.append(packed)
        elif kind == "set_animation":
            find_node(self.tree, path).animation = packed
        elif kind == "delete":
            if not path:
                self.tree = SceneTree()
            else:
                find_node(self.tree, path[:-1]).pop(path[-1], None)
        else:
            raise ValueError(f"a static scene cannot record a {kind!r} command")

    def get_scene(self) -> str:
        """The self-contained page of the scene (what ``Visualizer.static_html`` returns).

        The viewer's JavaScript, then every recorded command in the tree's
        order: each node's object, its properties, transform and animation.
        """
        commands = ""
        for node in walk(self.tree):
            recorded = [node.object, *node.properties, node.transform, node.animation]
            commands += "".join(create_command(data) for data in recorded if data is not None)
        viewer = (Path(VIEWER_ROOT) / "main.min.js").read_text()
        return PAGE.format(mainminjs=viewer, commands=commands)
