"""What a browser receives from a MeshCat server, for the tests of tests/viz.

The websocket client is tornado's (MeshCat's server runs on tornado): on connecting, the server sends
the whole scene tree as msgpack messages, then every later command.
"""

from __future__ import annotations

import asyncio
import socket

import numpy as np
import umsgpack


def scene_messages(web_url: str, idle_s: float = 1.0) -> list[dict]:
    """Every message a browser connecting to the server now receives, until idle_s passes without one."""
    import tornado.websocket

    async def collect() -> list[dict]:
        connection = await tornado.websocket.websocket_connect(web_url.replace("http://", "ws://").replace("/static/", "/"))
        messages = []
        try:
            while True:
                message = await asyncio.wait_for(connection.read_message(), idle_s)
                if message is None:
                    break
                messages.append(umsgpack.unpackb(message))
        except asyncio.TimeoutError:  # noqa: UP041 - not yet the builtin TimeoutError on Python 3.10 (requires-python >= 3.10)
            pass
        finally:
            connection.close()
        return messages

    return asyncio.run(collect())


def latest(messages: list[dict]) -> tuple[dict[str, dict], dict[str, np.ndarray]]:
    """The objects and the latest transform (4, 4) by path."""
    objects, transforms = {}, {}
    for message in messages:
        if message["type"] == "set_object":
            objects[message["path"]] = message["object"]
        elif message["type"] == "set_transform":
            transforms[message["path"]] = np.array(message["matrix"]).reshape(4, 4).T  # column-major
    return objects, transforms


def port_closed(url: str) -> bool:
    host, port = url.split("//")[1].split("/")[0].split(":")
    with socket.socket() as sock:
        sock.settimeout(1.0)
        return sock.connect_ex((host, int(port))) != 0
