"""A Meshcat scene recorded in this process, for a self-contained HTML page.

meshcat-python writes a static page by asking its server for it: a
subprocess (Python with tornado and ZeroMQ) that keeps the scene tree of
every command it was sent and inlines it with the viewer's JavaScript.
Starting, feeding and stopping that server took 0.3 s of the 0.5 s that
``viewer.html`` cost a run. :class:`SceneRecorder` is a window for a
:class:`meshcat.Visualizer` that keeps the same tree itself, by the server's
rules (meshcat.servers.zmqserver, ``handle_zmq``), and builds the same page
from it, byte for byte, without a server: ``meshcat.Visualizer(window=
SceneRecorder())``. :meth:`SceneRecorder.page` gives that page in pieces
to write one after the other: a Panda's page is 16 MB, and building it
as one text (each command added to the ones before, the page formatted,
a legend put in, the whole encoded) touched some 150 MB of fresh memory,
whose page faults were half the page's time.
"""

from __future__ import annotations

import base64
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import umsgpack
from meshcat.servers.tree import SceneTree, find_node, walk
from meshcat.servers.zmqserver import VIEWER_ROOT, create_command

try:
    import msgpack
except ImportError:  # the viewer extra installs it; umsgpack packs alone then
    msgpack = None


def _extension(value: Any) -> Any:
    """Meshcat's typed arrays (``umsgpack.Ext``) as msgpack's extension type, the same bytes."""
    if isinstance(value, umsgpack.Ext):
        return msgpack.ExtType(value.type, value.data)
    raise TypeError(f"a Meshcat command cannot hold a {type(value).__name__}")


def packed(data: Any) -> bytes:
    """``data`` (a lowered Meshcat command) in MessagePack, the bytes ``umsgpack.packb`` gives.

    Both write each value in its shortest form, floats as 64-bit and text
    as ``str`` (not ``bin``); a test packs every command of a run's page both ways.
    """
    if msgpack is None:
        return umsgpack.packb(data)
    return msgpack.packb(data, use_bin_type=True, default=_extension)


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


def _around(text: str, mark: str) -> tuple[str, str]:
    before, after = text.split(mark)
    return before, after


_BEFORE_DATA, _DATA, _AFTER_DATA = create_command(b"").partition("base64,")
_COMMAND = (_BEFORE_DATA + _DATA, _AFTER_DATA)
"""meshcat's command for the page (``create_command``) up to its base64 data, and after it."""


class SceneRecorder:
    """A Meshcat window that records the scene instead of sending it to a server."""

    def __init__(self) -> None:
        self.tree = SceneTree()

    def send(self, command: Any) -> None:
        """Apply one Meshcat command to the scene tree, as the server does."""
        data = command.lower()
        kind = data["type"]
        path = [part for part in data["path"].split("/") if part]
        packed_data = packed(data)
        if kind == "set_transform":
            find_node(self.tree, path).transform = packed_data
        elif kind == "set_object":
            node = find_node(self.tree, path)
            node.object, node.properties = packed_data, []
        elif kind == "set_property":
            find_node(self.tree, path).properties.append(packed_data)
        elif kind == "set_animation":
            find_node(self.tree, path).animation = packed_data
        elif kind == "delete":
            if not path:
                self.tree = SceneTree()
            else:
                find_node(self.tree, path[:-1]).pop(path[-1], None)
        else:
            raise ValueError(f"a static scene cannot record a {kind!r} command")

    def get_scene(self) -> str:
        """The self-contained page of the scene (what ``Visualizer.static_html`` returns)."""
        return b"".join(self.page()).decode("utf-8")

    def page(self, before_end: str = "") -> Iterator[bytes]:
        """The page of :meth:`get_scene` in UTF-8 pieces, ``before_end`` put before ``</body>``.

        The viewer's JavaScript, then every recorded command in the tree's
        order: each node's object, its properties, transform and animation,
        each as meshcat's server writes it (``create_command``).
        """
        start, rest = _around(PAGE.replace("{{", "{").replace("}}", "}"), "{mainminjs}")
        middle, end = _around(rest, "{commands}")
        yield start.encode()
        yield (Path(VIEWER_ROOT) / "main.min.js").read_text().encode()
        yield middle.encode()
        command_start, command_end = (part.encode() for part in _COMMAND)
        for node in walk(self.tree):
            for data in (node.object, *node.properties, node.transform, node.animation):
                if data is not None:
                    yield command_start + base64.b64encode(data) + command_end
        yield end.replace("</body>", before_end + "</body>", 1).encode()
