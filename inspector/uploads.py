"""Uploads refused by their size before viser has assembled them.

viser buffers every part of an upload and joins them before an `on_upload` callback sees the file,
so a cap checked in the callback comes after the memory is spent. The browser states the file's size
when the transfer starts (FileTransferStartUpload.size_bytes), then sends 512 kB parts; the check
below drops a transfer to one button as soon as the stated size, or the bytes actually received
(a hand-made client may understate), pass the cap. It is the one place that reaches into viser's
upload internals (viser 1.1: the GuiApi's `_current_file_upload_states` and its websocket handlers).
"""
from __future__ import annotations

from collections.abc import Callable

import viser
from viser._messages import FileTransferPart, FileTransferPartAck, FileTransferStartUpload
from viser._threadpool_exceptions import print_threadpool_errors

Refused = Callable[[str, int], None]  # (file name, its size in bytes as far as known)


def refuse_uploads_over(gui: viser.GuiApi, button: viser.GuiUploadButtonHandle, max_bytes: int,
                        refused: Refused) -> None:
    """Drop any upload to `button` larger than `max_bytes` when its start or a part arrives, and call
    `refused` once for it, in viser's callback threads as `on_upload` is. The browser still sends its
    remaining parts; viser ignores them."""
    transfers = gui._current_file_upload_states
    connection = gui._websock_interface
    button_id = button._impl.uuid

    def check(_client_id, message: FileTransferStartUpload | FileTransferPart) -> None:
        if message.source_component_uuid != button_id:
            return
        state = transfers.get(message.transfer_uuid)
        if state is None:
            return
        size = max(state["total_bytes"], state["transferred_bytes"])
        if size <= max_bytes or transfers.pop(message.transfer_uuid, None) is None:
            return
        # The page shows the button busy until its bytes are acknowledged: acknowledge them all, so that
        # another file can be picked.
        connection.queue_message(FileTransferPartAck(source_component_uuid=button_id,
                                                     transfer_uuid=message.transfer_uuid,
                                                     transferred_bytes=state["total_bytes"],
                                                     total_bytes=state["total_bytes"]))
        gui._thread_executor.submit(refused, state["filename"], size).add_done_callback(print_threadpool_errors)

    # Handlers run in order of registration: these come after viser's own, which create the state.
    connection.register_handler(FileTransferStartUpload, check)
    connection.register_handler(FileTransferPart, check)
