"""Every use of a viser internal, and the Mantine class names the app's CSS names, in one module.

viser offers no public way to do some of what the inspector needs: guard its websocket server's requests,
see every input before its callbacks run, refuse an upload before it is buffered, read its icons once, set
an input back without calling its callbacks, or screen what a page's message may change. Each function
below reaches one internal of viser 1.1 (the version pyproject.toml pins) and says which and why; the other
modules call these and keep their own logic. `check_hooks` tells, hook by hook, whether the installed viser
still has what each reaches (tests/test_viser_compat.py runs it), so an upgrade fails there, naming the
hook, rather than somewhere in the app.
"""
from __future__ import annotations

import importlib
import inspect
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import viser
import websockets
import websockets.asyncio.server
from viser._messages import FileTransferPart, FileTransferPartAck, FileTransferStartUpload, GuiUpdateMessage
from viser._threadpool_exceptions import print_threadpool_errors

# --- Mantine (viser's React component library) class names the app's CSS and tests select ------------
MANTINE_SCROLL_CONTENT = ".mantine-ScrollArea-content"  # a panel's or tab's scrolled content
MANTINE_TEXTAREA = "textarea.mantine-Textarea-input"  # a text area's editable box
MANTINE_NOTIFICATIONS = ".mantine-Notifications-root"  # the toasts' container (viser: top-left, inline style)


def input_row_selector(handle: Any) -> str:
    """CSS selector of the row viser draws an input in (its label's `for` is the input's id), as viser 1.1
    lays out a labelled input: the row div holds a div holding the label's wrapper."""
    return f'div:has(> div > * > label[for="{input_uuid(handle)}"])'


# --- the websocket server's request hook (viser.infra._infra) -------------------------------------------
class _ModuleView(types.ModuleType):
    """A module that answers as `real` does, except for the names given."""

    def __init__(self, real: types.ModuleType, **overrides):
        super().__init__(real.__name__)
        self.__dict__.update(overrides)
        self._real = real

    def __getattr__(self, name: str):
        return getattr(self._real, name)


def _infra() -> types.ModuleType:
    return importlib.import_module("viser.infra._infra")


def route_server_serve(serve: Callable) -> None:
    """Make viser's websocket server start through `serve` (called as websockets.asyncio.server.serve is).

    viser builds its websockets server inside a thread with its own `process_request` (it serves the page from
    the same socket) and offers no way to add one. `viser.infra._infra` reads `websockets.asyncio.server.serve`
    from its module global `websockets` when a server starts, so that global becomes a view of `websockets`
    whose `serve` is the one given. Done once per process; raises when viser builds its server otherwise."""
    infra = _infra()
    if isinstance(infra.websockets, _ModuleView):
        return
    problem = _serve_hook_problem()
    if problem:
        raise RuntimeError(f"viser {viser.__version__} builds its server in a way this inspector does not know "
                           f"({problem}); install the viser version pyproject.toml names")
    server_view = _ModuleView(websockets.asyncio.server, serve=serve)
    infra.websockets = _ModuleView(websockets, asyncio=_ModuleView(websockets.asyncio, server=server_view))


def _serve_hook_problem() -> str | None:
    infra = _infra()
    if not isinstance(infra.websockets, _ModuleView) and infra.websockets is not websockets:
        return "viser.infra._infra has no module global `websockets`"
    server = getattr(infra, "WebsockServer", None)
    if server is None:
        return "viser.infra._infra has no WebsockServer"
    if "websockets.asyncio.server.serve(" not in inspect.getsource(server):
        return "WebsockServer no longer starts through websockets.asyncio.server.serve"
    return None


# --- input handles (viser._gui_api, viser._gui_handles) --------------------------------------------------
def input_uuid(handle: Any) -> str:
    """The id viser gives an input (its element id in the page, the uuid its messages carry)."""
    return handle._impl.uuid


def stored_value(handle: Any) -> Any:
    """The value viser holds for an input, as a page's message set it (the `value` property's own field)."""
    return handle._impl.value


def update_time(handle: Any) -> float:
    """When viser last took a new value for the input (its `update_timestamp`)."""
    return handle._impl.update_timestamp


def input_callbacks(handle: Any) -> list:
    """The list of the input's callbacks that viser iterates when a new value arrives (`_impl.update_cb`)."""
    return handle._impl.update_cb


def replace_input_callbacks(handle: Any, callbacks: list) -> None:
    """Put `callbacks` (a list, or a list subclass) where viser reads the input's callbacks from; `on_update`
    and `remove_update_callback("all")` then append to and clear it."""
    handle._impl.update_cb = callbacks


def set_value_silently(handle: Any, value: Any) -> None:
    """Set an input's value in Python and in the pages, as its `value` setter does but without calling its
    callbacks again (the setter would: a value set back from inside a callback would run them twice)."""
    impl = handle._impl
    impl.value = value
    impl.gui_api._websock_interface.queue_message(GuiUpdateMessage(impl.uuid, {"value": value}))


class _InputRegistry(dict):
    """viser's uuid -> input handle registry of one GuiApi: `on_enter` sees each handle as it enters."""

    def __init__(self, existing: dict, on_enter: Callable[[Any], None]):
        self.on_enter = on_enter
        super().__init__(existing)
        for handle in existing.values():
            on_enter(handle)

    def __setitem__(self, uuid, handle) -> None:
        self.on_enter(handle)
        super().__setitem__(uuid, handle)


def on_every_input(gui: viser.GuiApi, on_enter: Callable[[Any], None]) -> None:
    """Call `on_enter(handle)` for every input of `gui`, those it has and each added later, before viser can
    deliver a page's value to it. Every new input enters `gui._gui_input_handle_from_uuid` (the registry
    viser's message handlers look inputs up in), so that dict becomes one that calls `on_enter`."""
    gui._gui_input_handle_from_uuid = _InputRegistry(gui._gui_input_handle_from_uuid, on_enter)


def input_handles(gui: viser.GuiApi) -> list:
    """The inputs of `gui` that viser still delivers messages to (a test's way to reach every one)."""
    return [h for h in list(gui._gui_input_handle_from_uuid.values()) if not h._impl.removed]


# A page sends only its inputs' values (viser 1.1's client: ControlPanel/Generated.tsx setValue,
# components/Button.tsx and ButtonGroup.tsx, all `updates: {value: ...}`).
CLIENT_UPDATE_PROPS = frozenset({"value"})


def screen_client_updates(gui: viser.GuiApi) -> None:
    """Drop every GuiUpdateMessage to `gui` that names a property other than `value`, before viser sees it.

    viser applies any property a client's GuiUpdateMessage names that its handle state has
    (`setattr(handle._impl, name, value)`): a hand-made message could replace an input's callbacks
    (`update_cb`, and with them every check on its value), mark it `removed`, or rewrite its `props`. The
    handler viser registered for the message (`GuiApi._handle_gui_updates`, in the GuiApi's connection's
    `_incoming_handlers`) is replaced in place by one that passes only what a browser sends."""
    handlers = gui._websock_interface._incoming_handlers.get(GuiUpdateMessage, [])
    viser_handler = gui._handle_gui_updates
    for i, handler in enumerate(handlers):
        if getattr(handler, "__wrapped__", None) == viser_handler:
            return
        if handler == viser_handler:
            async def screened(client_id, message: GuiUpdateMessage) -> None:
                if isinstance(message.updates, dict) and message.updates.keys() <= CLIENT_UPDATE_PROPS:
                    await viser_handler(client_id, message)

            screened.__wrapped__ = viser_handler
            handlers[i] = screened
            return
    raise RuntimeError(f"viser {viser.__version__} handles a page's input values in a way this inspector does "
                       "not know; install the viser version pyproject.toml names")


# --- uploads (viser._gui_api's upload state, viser._messages' file transfer messages) -------------------
def upload_transfers(gui: viser.GuiApi) -> dict[str, dict]:
    """viser's uploads in progress to `gui`: transfer uuid -> state with `filename`, `total_bytes` (as the page
    stated it), `transferred_bytes` (received). Popping one makes viser ignore the rest of its parts."""
    return gui._current_file_upload_states


def on_upload_progress(gui: viser.GuiApi, callback: Callable[[str, str], None]) -> None:
    """Call `callback(button uuid, transfer uuid)` when an upload to `gui` starts and as each part arrives,
    after viser's own handlers (which create and fill the state `upload_transfers` shows): handlers of the
    GuiApi's connection run in their order of registration."""
    def progress(_client_id, message: FileTransferStartUpload | FileTransferPart) -> None:
        callback(message.source_component_uuid, message.transfer_uuid)

    gui._websock_interface.register_handler(FileTransferStartUpload, progress)
    gui._websock_interface.register_handler(FileTransferPart, progress)


def acknowledge_upload(gui: viser.GuiApi, button_uuid: str, transfer_uuid: str, total_bytes: int) -> None:
    """Tell the page every byte of an upload arrived (it shows its button busy until then)."""
    gui._websock_interface.queue_message(FileTransferPartAck(source_component_uuid=button_uuid,
                                                             transfer_uuid=transfer_uuid,
                                                             transferred_bytes=total_bytes, total_bytes=total_bytes))


def in_callback_thread(gui: viser.GuiApi, function: Callable, *args) -> None:
    """Run `function(*args)` in the threads viser runs `gui`'s callbacks in, its errors printed as theirs are."""
    gui._thread_executor.submit(function, *args).add_done_callback(print_threadpool_errors)


# --- icons (viser._icons) --------------------------------------------------------------------------------
ICON_READER_MODULES = ("viser._icons", "viser._gui_api", "viser._gui_handles")  # each imports svg_from_icon


def icon_archive() -> Path | None:
    """viser's archive of tabler icons (`viser._icons.ICONS_DIR / "tabler-icons.zip"`); None when not there."""
    icons = importlib.import_module("viser._icons")
    path = Path(getattr(icons, "ICONS_DIR", "")) / "tabler-icons.zip"
    return path if path.is_file() else None


def icon_reader() -> Callable[[str], str]:
    """The function viser reads an icon's SVG text with (`viser._icons.svg_from_icon`)."""
    return importlib.import_module("viser._icons").svg_from_icon


def replace_icon_reader(reader: Callable[[str], str]) -> None:
    """Make viser read icons with `reader(name) -> svg text`: `svg_from_icon` in every module that imported it."""
    for name in ICON_READER_MODULES:
        module = importlib.import_module(name)
        if hasattr(module, "svg_from_icon"):
            module.svg_from_icon = reader


# --- the client build (package data) ---------------------------------------------------------------------
def client_build_html() -> Path:
    """viser's built web client's page (`viser/client/build/index.html`), which plays .viser recordings."""
    return Path(viser.__file__).parent / "client" / "build" / "index.html"


# --- the check of every hook -----------------------------------------------------------------------------
def _check_serve(_server: viser.ViserServer) -> str | None:
    return _serve_hook_problem()


def _check_inputs(server: viser.ViserServer) -> str | None:
    gui = server.gui
    registry = getattr(gui, "_gui_input_handle_from_uuid", None)
    if not isinstance(registry, dict):
        return "GuiApi has no _gui_input_handle_from_uuid dict"
    handle = gui.add_dropdown("viser_compat check", ("a", "b"))
    try:
        if registry.get(getattr(getattr(handle, "_impl", None), "uuid", None)) is not handle:
            return "a new input does not enter GuiApi._gui_input_handle_from_uuid under its _impl.uuid"
        impl = handle._impl
        missing = [a for a in ("value", "update_timestamp", "update_cb", "removed", "gui_api") if not hasattr(impl, a)]
        if missing:
            return f"an input's _impl has no {', '.join(missing)}"
        if not isinstance(impl.update_cb, list) or impl.value != "a":
            return "an input's _impl.update_cb is not a list or _impl.value is not its value"
        if not hasattr(impl.gui_api, "_websock_interface"):
            return "GuiApi has no _websock_interface"
    finally:
        handle.remove()
    return None


def _check_client_updates(server: viser.ViserServer) -> str | None:
    gui = server.gui
    handlers = getattr(getattr(gui, "_websock_interface", None), "_incoming_handlers", None)
    if not isinstance(handlers, dict):
        return "GuiApi's connection has no _incoming_handlers dict"
    viser_handler = getattr(gui, "_handle_gui_updates", None)
    if viser_handler is None or not any(h == viser_handler or getattr(h, "__wrapped__", None) == viser_handler
                                        for h in handlers.get(GuiUpdateMessage, [])):
        return "GuiApi._handle_gui_updates is not the registered GuiUpdateMessage handler"
    if "setattr(handle_state, prop_name" not in inspect.getsource(viser_handler):
        return "GuiApi._handle_gui_updates applies a page's updates differently (see CLIENT_UPDATE_PROPS)"
    return None


def _check_uploads(server: viser.ViserServer) -> str | None:
    gui = server.gui
    if not isinstance(getattr(gui, "_current_file_upload_states", None), dict):
        return "GuiApi has no _current_file_upload_states dict"
    if not hasattr(getattr(gui, "_thread_executor", None), "submit"):
        return "GuiApi has no _thread_executor"
    source = inspect.getsource(type(gui)._handle_file_transfer_start)
    if not all(f'"{key}"' in source for key in ("filename", "total_bytes", "transferred_bytes")):
        return "an upload's state no longer has filename, total_bytes and transferred_bytes"
    fields = {"source_component_uuid", "transfer_uuid"}
    for message in (FileTransferStartUpload, FileTransferPart):
        if not fields <= set(inspect.signature(message).parameters):
            return f"{message.__name__} has no source_component_uuid or transfer_uuid"
    return None


def _check_icons(_server: viser.ViserServer) -> str | None:
    if icon_archive() is None:
        return "viser._icons has no ICONS_DIR with tabler-icons.zip"
    if not callable(icon_reader()) or "<svg" not in icon_reader()("folder"):
        return "viser._icons.svg_from_icon does not read an icon's svg"
    if not any(hasattr(importlib.import_module(m), "svg_from_icon") for m in ICON_READER_MODULES[1:]):
        return "viser._gui_api and viser._gui_handles no longer import svg_from_icon"
    return None


def _check_client_build(_server: viser.ViserServer) -> str | None:
    path = client_build_html()
    if not path.is_file() or "<head>" not in path.read_text(encoding="utf-8"):
        return f"{path} is missing or has no <head>"
    return None


HOOKS: dict[str, Callable[[viser.ViserServer], str | None]] = {
    "route_server_serve": _check_serve, "input handles": _check_inputs, "screen_client_updates":
    _check_client_updates, "uploads": _check_uploads, "icons": _check_icons, "client_build_html": _check_client_build}


def check_hooks(server: viser.ViserServer) -> dict[str, str]:
    """Each hook whose target the installed viser lacks -> what is missing (empty: all found). `server`: a
    running ViserServer whose GuiApi the input and upload hooks are tried on (one input is added and removed)."""
    problems = {}
    for name, check in HOOKS.items():
        try:
            problem = check(server)
        except Exception as exc:  # noqa: BLE001 - a changed internal may fail in any way
            problem = f"{type(exc).__name__}: {exc}"
        if problem:
            problems[name] = problem
    return problems
