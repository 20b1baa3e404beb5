"""A live trial's frames, written as viser writes them and sent straight to the tab (issue 25):
the document and arrays are viser's own for the same update; the relay's line sends a frame
only for a node the tab has (one that comes first waits for it), in one order with viser's
messages, and a newer frame replaces one not yet sent.
That the frames move what the browser draws is tested in tests/web/test_devices.py."""

from __future__ import annotations

import asyncio
import threading
from unittest.mock import MagicMock

import msgspec
import numpy as np
import pytest
import viser
import zstandard
from websockets.sync.client import connect

from herding.config import preset
from herding.world import reset
from server.relay import VISER_SUBPROTOCOL, TabLine
from server.scene import FieldView
from server.viser_wire import (
    ADDS,
    REMOVES,
    NodeUpdates,
    node_changes,
    read_window,
    stored_zstd,
)
from tests.serverkit import wait_until

CAMERA = msgspec.msgpack.encode({
    "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, 0.0, 7.7],
    "fov": 0.14, "near": 0.01, "far": 100.0, "image_height": 520, "image_width": 900,
    "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 1.0, 0.0]})
"""A tab's first camera state, by which viser learns of it."""


def _window(*messages: dict) -> bytes:
    """A window of messages in viser's form, with no arrays."""
    inner = msgspec.msgpack.encode({"messages": messages, "timestampSec": 0.0,
                                    "binaryBufferLengths": ()})
    packed = zstandard.ZstdCompressor(level=1).compress(inner)
    return len(inner).to_bytes(8, "little") + len(packed).to_bytes(8, "little") + packed


def test_a_frame_is_the_window_viser_itself_sends_for_the_same_update():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    received: list[bytes] = []
    stop = threading.Event()

    def tab() -> None:
        with connect(f"ws://127.0.0.1:{server.get_port()}", subprotocols=[VISER_SUBPROTOCOL],
                     max_size=None) as ws:
            ws.send(CAMERA)
            while not stop.is_set():
                try:
                    received.append(ws.recv(timeout=0.1))
                except TimeoutError:
                    pass

    thread = threading.Thread(target=tab, daemon=True)
    thread.start()
    try:
        wait_until(lambda: len(server.get_clients()) == 1, "viser reports the tab")
        (client,) = server.get_clients().values()
        rng = np.random.default_rng(3)
        start = rng.normal(size=(9, 3)).astype(np.float32)
        node = client.scene.add_batched_meshes_simple(
            "/discs-test", np.zeros((3, 3), np.float32), np.array([[0, 1, 2]], np.uint32),
            batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (9, 1)), batched_positions=start)
        client.flush()
        wait_until(lambda: (ADDS, "/discs-test") in [c for raw in list(received)
                                                     for c in node_changes(raw)],
                   "the tab has the node")
        moved = rng.normal(size=(9, 3)).astype(np.float32)
        colours = rng.integers(0, 256, size=(9, 3)).astype(np.uint8)
        with client.atomic():  # the two properties a frame sets, in one window
            node.batched_positions = moved
            node.batched_colors = colours
        client.flush()

        def update() -> bytes | None:
            for raw in list(received):
                names = [m["name"] for m in read_window(raw)[0]["messages"]
                         if m["type"] == "SceneNodeUpdateMessage"]
                if names.count("/discs-test") == 2:
                    return raw
            return None

        wait_until(lambda: update() is not None, "viser sends the update")
        theirs = update()
        assert theirs is not None
        owner = str(client.client_id)
        one = {"batched_positions": moved, "batched_colors": colours}
        ours = [NodeUpdates("/discs-test", owner, {key: value}).encode({key: value})
                for key, value in one.items()]
        their_doc, their_arrays = read_window(theirs)
        # viser sends each property in a message of its own; ours, one window each, the same
        for message, (our_doc, our_arrays), value in zip(
                their_doc["messages"], map(read_window, ours), one.values(), strict=True):
            (mine,) = our_doc["messages"]
            index = next(iter(message["updates"].values()))["__binary_index"]
            assert {**mine, "updates": {k: {**v, "__binary_index": index}
                                        for k, v in mine["updates"].items()}} == message
            assert our_arrays == value.tobytes()
        assert their_arrays.startswith(moved.tobytes()) and colours.tobytes() in their_arrays
        both = NodeUpdates("/discs-test", owner, one).encode(one)
        (frame,) = read_window(both)[0]["messages"]
        assert frame["updates"].keys() == one.keys() and frame["owner"] == owner
        assert read_window(both)[1].startswith(moved.tobytes())
    finally:
        stop.set()
        thread.join(5)
        server.stop()


def test_updates_of_other_properties_or_shapes_are_refused():
    updates = NodeUpdates("/n", "1", {"batched_positions": np.zeros((2, 3), np.float32)})
    with pytest.raises(ValueError, match="batched_colors"):
        updates.encode({"batched_colors": np.zeros((2, 3), np.uint8)})
    with pytest.raises(ValueError, match=r"shape \(3, 3\)"):
        updates.encode({"batched_positions": np.zeros((3, 3), np.float32)})


class FakeSocket:
    """What a line writes to, kept."""

    def __init__(self) -> None:
        self.sent: list[bytes | str] = []

    async def send_bytes(self, data: bytes) -> None:
        self.sent.append(data)

    async def send_text(self, data: str) -> None:
        self.sent.append(data)


class FakeStage:
    bytes_out = 0


def test_a_line_sends_frames_only_for_a_node_the_tab_has_and_the_newest_only():
    async def scenario() -> list[bytes | str]:
        ws, stage = FakeSocket(), FakeStage()
        line = TabLine(ws, stage, asyncio.get_running_loop())  # type: ignore[arg-type]
        sender = asyncio.create_task(line.send_frames())

        async def settle() -> None:
            for _ in range(5):
                await asyncio.sleep(0)

        line.send("/discs-1", b"early")  # before the tab has the node: it waits for it
        await settle()
        assert ws.sent == []
        await line.forward(_window({"type": ADDS, "name": "/discs-1"}))
        await settle()
        line.send("/discs-1", b"two")  # replaced, from another thread, before it went out
        thread = threading.Thread(target=line.send, args=("/discs-1", b"three"))
        thread.start()
        thread.join()
        await settle()
        woken = threading.Thread(target=line.send, args=("/discs-1", b"four"))
        woken.start()  # a wake-up from another thread alone
        woken.join()
        await settle()
        line.send("/discs-0", b"old drawing")  # another drawing's node: never sent
        await settle()
        await line.forward(_window({"type": REMOVES, "name": "/discs-1"}))
        line.send("/discs-1", b"after the reset")
        await settle()
        await line.forward("text")
        line.close()
        line.send("/discs-1", b"closed")
        await settle()
        sender.cancel()
        assert stage.bytes_out == sum(len(m) for m in ws.sent)
        return ws.sent

    sent = asyncio.run(scenario())
    frames = [m for m in sent if isinstance(m, bytes) and len(m) < 16]
    assert frames == [b"early", b"three", b"four"]
    assert len(sent) == 6 and sent[-1] == "text"  # the add, 3 frames, the remove, the text


def test_the_nodes_a_window_adds_and_removes_are_read_in_order():
    raw = _window({"type": ADDS, "name": "/a"}, {"type": "SceneNodeUpdateMessage", "name": "/a"},
                  {"type": REMOVES, "name": "/a"}, {"type": ADDS, "name": "/b"})
    assert list(node_changes(raw)) == [(ADDS, "/a"), (REMOVES, "/a"), (ADDS, "/b")]
    assert list(node_changes(b"short")) == []


def test_a_frame_moves_every_disc_and_colours_the_targets_inside_the_region():
    config = preset("paper")
    client = MagicMock()
    client.client_id = 7
    view = FieldView(client, config, (0,))
    world = reset(config, 3)
    inside = np.arange(config.n_targets) % 2 == 0
    document, arrays = read_window(view.frame(world.herder_pos[0], world.target_pos[0],
                                              inside.tolist()))
    (message,) = document["messages"]
    assert message["name"] == view.name and message["owner"] == "7"
    sizes = document["binaryBufferLengths"]
    positions = np.frombuffer(arrays[:sizes[0]], np.float32).reshape(-1, 3)
    start = -(-sizes[0] // 8) * 8
    colours = np.frombuffer(arrays[start:start + sizes[1]], np.uint8).reshape(-1, 3)
    herders = world.herder_pos[0]
    np.testing.assert_array_equal(positions[:, :2], np.concatenate(
        [herders[[0]], herders, world.target_pos[0]]).astype(np.float32))  # ring, herders, targets
    targets = colours[3:]
    assert (targets[inside] == targets[inside][0]).all()
    assert (targets[~inside] == targets[~inside][0]).all()
    assert not (targets[inside][0] == targets[~inside][0]).all()
    assert (positions[0, 2] < positions[1:, 2]).all()  # the ring under the discs


@pytest.mark.parametrize("size", [1, 255, 256, 70_000, 128 << 10])
def test_a_stored_zstd_frame_is_read_back_by_zstd_as_its_bytes(size):
    data = np.random.default_rng(size).bytes(size)
    frame = stored_zstd(data)
    assert zstandard.ZstdDecompressor().decompress(frame) == data
    assert zstandard.ZstdDecompressor().decompress(frame, max_output_size=size) == data
    params = zstandard.get_frame_parameters(frame)
    assert params.content_size == size and not params.has_checksum


def test_a_document_too_large_for_one_raw_block_is_refused():
    with pytest.raises(ValueError, match="raw block"):
        stored_zstd(bytes((128 << 10) + 1))


def test_updates_given_as_bytes_are_the_updates_given_as_arrays():
    rng = np.random.default_rng(5)
    one = {"batched_positions": rng.normal(size=(7, 3)).astype(np.float32),
           "batched_colors": rng.integers(0, 256, (7, 3)).astype(np.uint8)}
    updates = NodeUpdates("/n", "1", one)
    doc, arrays = read_window(updates.encode(one))
    doc2, arrays2 = read_window(updates.encode_buffers([v.tobytes() for v in one.values()]))
    assert {**doc, "timestampSec": 0} == {**doc2, "timestampSec": 0}
    assert arrays == arrays2 and arrays.startswith(one["batched_positions"].tobytes())
    with pytest.raises(ValueError, match="bytes"):
        updates.encode_buffers([b"", b""])
