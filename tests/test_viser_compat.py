"""Every viser internal the inspector reaches is still where `inspector/viser_compat.py` looks for it (a viser
upgrade fails here, naming the hook), and a hand-made websocket message can change an input's value only.

The forged messages go through a real websocket to a real ViserServer, as a page's would, no browser."""
from __future__ import annotations

import contextlib
import io
import threading

import msgspec
import pytest
import viser
import websockets.sync.client

from inspector import viser_compat
from inspector.guarded_inputs import GuardedCallbacks, guard_inputs
from inspector.viser_icons import use_one_archive


@pytest.fixture
def server():
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield server
    with contextlib.redirect_stdout(io.StringIO()):
        server.stop()


@pytest.mark.parametrize("hook", sorted(viser_compat.HOOKS))
def test_each_hook_finds_its_target_in_the_installed_viser(server, hook):
    assert viser_compat.HOOKS[hook](server) is None, f"viser {viser.__version__}: hook {hook!r} lost its target"


def test_every_hook_is_checked_and_all_pass(server):
    assert viser_compat.check_hooks(server) == {}
    assert {"route_server_serve", "input handles", "screen_client_updates", "uploads", "icons",
            "client_build_html"} == set(viser_compat.HOOKS)


def test_a_missing_target_is_named(server, monkeypatch, tmp_path):
    import viser._icons

    monkeypatch.setattr(viser._icons, "ICONS_DIR", tmp_path)  # an upgrade that moved the icons
    monkeypatch.delattr(type(server.gui), "_handle_gui_updates")
    problems = viser_compat.check_hooks(server)
    assert set(problems) == {"icons", "screen_client_updates"}
    assert "tabler-icons.zip" in problems["icons"] and "_handle_gui_updates" in problems["screen_client_updates"]


def test_the_icons_read_from_one_archive_are_viser_s(server):
    before = viser_compat.icon_reader()("folder")
    use_one_archive()
    assert getattr(viser_compat.icon_reader(), "one_archive", False)
    assert viser_compat.icon_reader()("folder") == before
    button = server.gui.add_button("Open", icon=viser.Icon.FOLDER)  # viser's own modules read it so
    assert button.icon == viser.Icon.FOLDER


def test_a_set_back_value_reaches_the_pages_without_running_callbacks(server):
    dropdown = server.gui.add_dropdown("Pick", ("a", "b"))
    calls = []
    dropdown.on_update(lambda _: calls.append(dropdown.value))
    viser_compat.set_value_silently(dropdown, "b")
    assert dropdown.value == "b" and calls == []
    assert viser_compat.input_uuid(dropdown) in viser_compat.input_row_selector(dropdown)


# --- a page's messages may set values, nothing else ------------------------------------------------------
@pytest.fixture
def tab(server):
    """(the server, its ClientHandle for a websocket of ours, a function sending a hand-made message on it)."""
    clients, connected = [], threading.Event()
    server.on_client_connect(lambda client: (clients.append(client), connected.set()))
    socket = websockets.sync.client.connect(f"ws://127.0.0.1:{server.get_port()}", max_size=None, max_queue=None,
                                            subprotocols=[f"viser-v{viser.__version__}"])
    # viser counts a page as connected once it has reported its camera
    socket.send(msgspec.msgpack.encode({"type": "ViewerCameraMessage", "wxyz": [1, 0, 0, 0], "position": [0, 0, 5],
                                        "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 480,
                                        "image_width": 640, "look_at": [0, 0, 0], "up_direction": [0, 0, 1]}))
    assert connected.wait(30)

    def send(uuid: str, updates: dict) -> None:
        socket.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": updates}))

    yield server, clients[0], send
    socket.close()


@pytest.mark.parametrize("forged", [{"update_cb": [], "value": "forged"}, {"value": "forged", "update_cb": []},
                                    {"removed": True}, {"update_cb": []}, {"value": "b", "label": "x"},
                                    {"sync_cb": None}, {"no_such_property": 1}])
def test_a_forged_update_of_anything_but_the_value_is_dropped(tab, forged):
    server, client, send = tab
    said, acted, seen = [], [], threading.Event()
    guard_inputs(client.gui, lambda title, body, error: said.append(body))
    mine = client.gui.add_dropdown("Method", ("a", "b"), initial_value="a")
    mine.on_update(lambda _: (acted.append(mine.value), seen.set()))
    shared = server.gui.add_dropdown("Shared", ("a", "b"), initial_value="a")  # viser's own, unscreened
    send(viser_compat.input_uuid(shared), {"update_cb": []})
    send(viser_compat.input_uuid(mine), forged)
    send(viser_compat.input_uuid(mine), {"value": "b"})  # what a browser sends, after the forged one
    assert seen.wait(30)
    assert acted == ["b"] and mine.value == "b" and mine.label == "Method" and said == []
    assert isinstance(viser_compat.input_callbacks(mine), GuardedCallbacks)
    assert mine in viser_compat.input_handles(client.gui)  # not marked removed
    assert viser_compat.input_callbacks(shared) == []  # the same message replaced an unscreened input's callbacks


def test_a_value_the_widget_does_not_offer_is_still_set_back(tab):
    server, client, send = tab
    said, told = [], threading.Event()
    guard_inputs(client.gui, lambda title, body, error: (said.append(body), told.set()))
    mine = client.gui.add_dropdown("Method", ("a", "b"), initial_value="a")
    acted = []
    mine.on_update(lambda _: acted.append(mine.value))
    send(viser_compat.input_uuid(mine), {"value": "forged"})
    assert told.wait(30) and "Method" in said[0] and mine.value == "a" and acted == []


def test_screening_twice_keeps_one_screen(server):
    viser_compat.screen_client_updates(server.gui)
    viser_compat.screen_client_updates(server.gui)
    handlers = server.gui._websock_interface._incoming_handlers[viser_compat.GuiUpdateMessage]
    assert sum(getattr(h, "__wrapped__", None) == server.gui._handle_gui_updates for h in handlers) == 1
    assert server.gui._handle_gui_updates not in handlers
