"""Messages a page could send, made by hand for the tests that check what the app refuses.

viser has no public way to deliver a client message, so this test module is the one place the tests
reach its internals (the app's own uses are in inspector/viser_compat.py)."""
from __future__ import annotations

import asyncio

import viser

from inspector.viser_compat import input_uuid


def forge_value(client: viser.ClientHandle, handle, value) -> None:
    """Set `handle` to `value` as a hand-made websocket message of this client does (viser's own handler)."""
    from viser._messages import GuiUpdateMessage
    gui = client.gui
    asyncio.run_coroutine_threadsafe(gui._handle_gui_updates(client.client_id, GuiUpdateMessage(
        input_uuid(handle), {"value": value})), gui._event_loop).result(timeout=10)


def send_from_client(server: viser.ViserServer, message) -> None:
    """Deliver `message` through viser's own dispatch, as a websocket message from a page arrives."""
    asyncio.run_coroutine_threadsafe(server._websock_server._handle_incoming_message("client", message),
                                     server.gui._event_loop).result(30)


def upload_start(button, transfer: str, size_bytes: int, n_parts: int):
    """The message that starts an upload of `n_parts` parts to `button`."""
    from viser._messages import FileTransferStartUpload
    return FileTransferStartUpload(input_uuid(button), transfer, f"{transfer}.jsonl", "", n_parts, size_bytes)


def upload_part(button, transfer: str, index: int, content: bytes):
    from viser._messages import FileTransferPart
    return FileTransferPart(input_uuid(button), transfer, index, content)
