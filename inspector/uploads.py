"""Uploads refused by their size before viser has assembled them.

viser buffers every part of an upload and joins them before an `on_upload` callback sees the file,
so a cap checked in the callback comes after the memory is spent. The browser states the file's size
when the transfer starts (FileTransferStartUpload.size_bytes), then sends 512 kB parts; the check
below drops a transfer to one button as soon as the stated size, or the bytes actually received
(a hand-made client may understate), pass the cap. viser's upload state and messages are reached through
`viser_compat` (`upload_transfers`, `on_upload_progress`, `acknowledge_upload`).
"""
from __future__ import annotations

from collections.abc import Callable

import viser

from .viser_compat import acknowledge_upload, in_callback_thread, input_uuid, on_upload_progress, upload_transfers

Refused = Callable[[str, int], None]  # (file name, its size in bytes as far as known)


def refuse_uploads_over(gui: viser.GuiApi, button: viser.GuiUploadButtonHandle, max_bytes: int,
                        refused: Refused) -> None:
    """Drop any upload to `button` larger than `max_bytes` when its start or a part arrives, and call
    `refused` once for it, in viser's callback threads as `on_upload` is. The browser still sends its
    remaining parts; viser ignores them."""
    transfers = upload_transfers(gui)
    button_id = input_uuid(button)

    def check(to_button: str, transfer_uuid: str) -> None:
        if to_button != button_id:
            return
        state = transfers.get(transfer_uuid)
        if state is None:
            return
        size = max(state["total_bytes"], state["transferred_bytes"])
        if size <= max_bytes or transfers.pop(transfer_uuid, None) is None:
            return
        # The page shows the button busy until its bytes are acknowledged: acknowledge them all, so that
        # another file can be picked.
        acknowledge_upload(gui, button_id, transfer_uuid, state["total_bytes"])
        in_callback_thread(gui, refused, state["filename"], size)

    on_upload_progress(gui, check)
